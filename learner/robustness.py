"""A model on its own stage and on variations it was not tuned on: `python -m learner.robustness --model M`.

Issue 19's robustness bar: on a narrower camera, a noisier laser, more and faster people, denser
obstacles and a larger room, greedy success within `MARGIN` (3 points) of the model's own stage. Each
variation (`VARIATIONS`, the one table of them) is a set of config overrides per stage, on top of the
model's training config; a stage a row has no overrides for is not varied that way (the static
stage has no people and no camera, a model without semantic inputs no camera). Every variation plays
its episodes from the same seed as the stage (`--seed`); the printed interval is each success's Wilson
95 % interval.

Prints one line per variation (success, its interval, the difference to the stage, collisions,
time-outs, human-zone steps per episode) and progress on stderr; with `--json` the lines go to stderr
too and stdout gets one JSON object. Exit code 0 when every variation is within the margin, 1 when
one is not, 2 on bad input.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import asdict

import torch

from common.config import STAGES, ConfigError, apply_overrides
from common.policy import Policy
from learner.greedy_eval import GreedyResult, evaluate_greedy, model_config
from learner.progress import json_line

MARGIN = 0.03  # the bar: success within this of the model's own stage

_OBSTACLES = ["arena.num_static_obstacles=16"]
# name: (what it is, {stage: overrides}). The base settings are common/config.py's ArenaConfig defaults:
# a 360 deg camera, no laser noise, 1 human at 0.1 m/s on semantic, 6 at 0.5-1.0 m/s on crowd, 8 static
# obstacles, a 4 m room (crowd: 8 m)
VARIATIONS: dict[str, tuple[str, dict[str, list[str]]]] = {
    "camera_90": ("ARENA2D's 90 deg camera",
                  {"semantic": ["arena.detection_fov_deg=90"], "crowd": ["arena.detection_fov_deg=90"]}),
    "laser_high": ("the high laser noise level (common/arena/noise.py)",
                   {stage: ["arena.noise=high"] for stage in STAGES}),
    "more_people": ("3 humans on semantic, 12 on crowd",
                    {"semantic": ["arena.num_humans=3"], "crowd": ["arena.crowd_num_humans=12"]}),
    "faster_people": ("humans at 0.3 m/s on semantic, 0.65-1.3 m/s on crowd",
                      {"semantic": ["arena.human_speed=0.3"],
                       "crowd": ["arena.human_speed_min=0.65", "arena.human_speed_max=1.3"]}),
    "denser_obstacles": ("16 static obstacles instead of 8",
                         {"static": _OBSTACLES, "dynamic": _OBSTACLES, "semantic": _OBSTACLES,
                          "crowd": ["arena.crowd_num_static_obstacles=16"]}),
    "larger_room": ("a 6 m room instead of 4 m (crowd: 12 m instead of 8 m)",
                    {"static": ["arena.size=6"], "dynamic": ["arena.size=6"], "semantic": ["arena.size=6"],
                     "crowd": ["arena.crowd_size=12"]}),
}
CAMERA_VARIATIONS = ("camera_90",)  # those that need a model with semantic inputs


def variations_for(stage: str, semantic: bool) -> list[str]:
    """The variations that apply to a model with (or without) semantic inputs on `stage`."""
    return [name for name, (_, per_stage) in VARIATIONS.items()
            if stage in per_stage and (semantic or name not in CAMERA_VARIATIONS)]


def _line(name: str, result: GreedyResult, base: GreedyResult | None) -> str:
    diff = "" if base is None else f" {100 * (result.success_rate - base.success_rate):+5.1f} pts"
    return (f"{name:18s} success {result.success_rate:6.1%} [{result.success_low:.1%}, {result.success_high:.1%}]"
            f"{diff}, collisions {result.collision_rate:.1%}, timeouts {result.timeout_rate:.1%}, "
            f"human-zone steps/episode {result.human_violation_steps_per_episode:.2f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m learner.robustness",
        description="Greedy success of a model on its stage and on variations of it it was not trained on "
                    f"({', '.join(VARIATIONS)}); the bar is within {MARGIN:.0%} of the stage.",
    )
    parser.add_argument("--model", required=True, help="model file (model.pt of a run, or models/*.pt)")
    parser.add_argument("--stage", choices=STAGES, help="the stage to vary (default: the model's own)")
    parser.add_argument("--only", action="append", choices=list(VARIATIONS), metavar="NAME",
                        help="play only this variation (repeatable; default: every one that applies)")
    parser.add_argument("--episodes", type=int, default=2000, help="episodes per variation and for the stage")
    parser.add_argument("--seed", type=int, default=777)
    parser.add_argument("--num-envs", type=int, default=10)
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                        help="config override on top of the model's training config, for the stage and every "
                             "variation (repeatable)")
    parser.add_argument("--json", action="store_true", help="print the results as one JSON object at the end")
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.num_envs < 1:
        parser.error("--episodes and --num-envs must be >= 1")
    torch.set_num_threads(1)
    try:
        policy = Policy.from_model_file(args.model)
        config = model_config(policy, args.stage, args.overrides)
        stage = config.arena.stage
        names = variations_for(stage, policy.layout.semantic)
        if args.only:
            refused = [n for n in args.only if n not in names]
            if refused:
                raise ValueError(f"{', '.join(refused)} does not apply to a {stage} model "
                                 f"{'with' if policy.layout.semantic else 'without'} semantic inputs; "
                                 f"these do: {', '.join(names)}")
            names = [n for n in names if n in args.only]
        configs = {name: apply_overrides(config, VARIATIONS[name][1][stage]).validate() for name in names}
    except (OSError, ValueError, ConfigError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    results: dict[str, GreedyResult] = {}
    started = time.perf_counter()
    for i, (name, cfg) in enumerate({stage: config, **configs}.items()):
        print(f"[{i + 1}/{len(configs) + 1}] {name}: {args.episodes} episodes ({time.perf_counter() - started:.0f} s)",
              file=sys.stderr, flush=True)
        results[name] = evaluate_greedy(policy, cfg, args.episodes, args.seed, args.num_envs)
    base = results[stage]
    behind = [n for n in names if results[n].success_rate < base.success_rate - MARGIN]
    table = sys.stderr if args.json else sys.stdout
    print(_line(stage, base, None), file=table)
    for name in names:
        print(_line(name, results[name], base) + ("  (behind)" if name in behind else ""), file=table)
    print(f"{len(names) - len(behind)} of {len(names)} variations within {MARGIN:.0%} of {stage}"
          + (f"; behind: {', '.join(behind)}" if behind else ""), file=table)
    if args.json:
        print(json_line({"model": args.model, "stage": stage, "episodes": args.episodes, "seed": args.seed,
                         "margin": MARGIN, "behind": behind,
                         "results": {n: {**asdict(r), "overrides": VARIATIONS[n][1][stage] if n in VARIATIONS else []}
                                     for n, r in results.items()}}), end="")
    return 1 if behind else 0


if __name__ == "__main__":
    sys.exit(main())
