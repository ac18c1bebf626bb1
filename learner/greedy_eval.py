"""Greedy evaluation of a trained model in the simulator: `python -m learner.greedy_eval --model PATH`.

Runs the model with epsilon = 0 on seeded episodes of a stage (its own by default) in a
`VectorArena`, in this process, and prints success rate (with a Wilson 95% interval), collision and
timeout rates, human/robot violation counts, mean return and mean episode length, and the field's
social-navigation metrics (the same definitions as `deploy.evaluate`'s, docs/metrics.md; in `--json`
under "metrics"), from the true trajectory of every episode. This is the
measure behind the training bars ("greedy evaluation success >= 95% over 100 episodes"); the
deployment-path comparison against DWA and the navigation stack is `python -m deploy.evaluate`.

Episodes are counted per env until each env has finished its share, so the set of episodes depends
only on the seed and the model, never on timing.

`--family NAME` plays a scenario family instead (`common.arena.families`: circle crossing, a corridor,
a doorway, ...): episode i is the family's seeded scenario i, the same ones `python -m deploy.evaluate
--protocol seeded --family NAME` hands the planners (from `evaluation.seed`; `--seed` seeds the sensor
noise), loaded with `VectorArena.load_scenario`, each lasting `evaluation.time_limit_s` as a run there.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np
import torch

from common.arena.families import FAMILIES, family_scenarios
from common.arena.scenario import Scenario
from common.arena.variety import without_variety
from common.arena.vector import VectorArena
from common.config import STAGES, Config, ConfigError, apply_overrides
from common.policy import Policy
from common.stats import wilson_interval
from deploy.evaluation.metrics import CONTACT_LABELS, RunMetrics, run_metrics
from deploy.evaluation.shortest import shortest_path_length
from deploy.evaluation.summary import aggregate
from deploy.evaluation.trajectory import Trajectory, TrajectoryLog
from learner.progress import json_line

log = logging.getLogger("learner")


@dataclass
class GreedyResult:
    stage: str
    episodes: int
    successes: int
    success_rate: float
    success_low: float  # Wilson 95% interval
    success_high: float
    collision_rate: float
    timeout_rate: float
    human_violation_steps_per_episode: float
    # of those, the steps while the goal lay outside every human's zone: time near a human the robot
    # could have avoided (the rest is a goal that cannot be reached without entering a zone)
    avoidable_human_steps_per_episode: float
    robot_violation_steps_per_episode: float
    episodes_with_human_violation: float  # fraction
    mean_return: float
    mean_length: float
    env_steps: int
    seconds: float
    error: str = ""  # why no episode could be played (weights that are not finite); empty when they were
    # the social-navigation metrics (deploy.evaluation.summary.PlannerSummary as a dict, docs/metrics.md)
    # when asked for (`social_metrics`, the command line always): empty otherwise
    metrics: dict = field(default_factory=dict)
    family: str = ""  # the scenario family played (`--family`), empty for the stage's random episodes

    @classmethod
    def failed(cls, stage: str, error: str) -> GreedyResult:
        """The result of an evaluation that could not run: no episodes, no success, `error` says why."""
        return cls(stage=stage, episodes=0, successes=0, success_rate=0.0, success_low=0.0, success_high=0.0,
                   collision_rate=0.0, timeout_rate=0.0, human_violation_steps_per_episode=0.0,
                   avoidable_human_steps_per_episode=0.0, robot_violation_steps_per_episode=0.0,
                   episodes_with_human_violation=0.0, mean_return=0.0, mean_length=0.0, env_steps=0, seconds=0.0,
                   error=error)


class EpisodeRecorder:
    """The true trajectory of every env's running episode in a `VectorArena` and the metrics of each
    finished one (`deploy.evaluation.metrics`): pass `on_episode_end` to the VectorArena, `start` every
    env after its reset, then `stepped` after every step."""

    def __init__(self, config: Config):
        self.config = config
        self.logs: dict[int, TrajectoryLog] = {}
        self.shortest: dict[int, float] = {}
        self.ended: dict[int, Trajectory] = {}  # env -> its ended episode, its outcome still to be set

    def start(self, i: int, world) -> None:
        """A new episode in env i: its first state and its SPL reference."""
        self.logs[i] = TrajectoryLog(world)
        self.logs[i].record(world.time)
        self.shortest[i] = shortest_path_length(world.scenario, self.config)

    def on_episode_end(self, i: int, world) -> None:
        """The final state, and the trajectory while the world still holds the episode's people and goal
        (the next episode's may be others)."""
        self.logs[i].record(world.time)
        self.ended[i] = self.logs[i].trajectory("timeout")

    def stepped(self, worlds: list, events: dict, done: np.ndarray) -> dict[int, RunMetrics]:
        """Record the running episodes' new states; returns the metrics of the episodes that ended
        (outcome "goal", else "collision", else "timeout") and starts the next ones."""
        finished = {}
        for i, world in enumerate(worlds):
            if not done[i]:
                self.logs[i].record(world.time)
                continue
            outcome = "goal" if events["goal"][i] else "collision" if events["collision"][i] else "timeout"
            r = self.config.rewards
            trajectory = replace(self.ended.pop(i), outcome=outcome)
            finished[i] = run_metrics(trajectory, self.shortest[i], r.human_safety_distance, r.robot_safety_distance)
            self.start(i, world)
        return finished


def evaluate_greedy(policy: Policy, config: Config, episodes: int = 100, seed: int = 12345,
                    num_envs: int = 10, social_metrics: bool = False, scenarios: list[Scenario] | None = None,
                    family: str = "") -> GreedyResult:
    """Run `episodes` greedy episodes (split evenly over `num_envs` arenas) and summarise them; with
    `social_metrics` also record every episode's trajectory and add the field's metrics
    (`GreedyResult.metrics`; about 1 ms per env step and 10 ms per episode more). With `scenarios`
    (those of scenario `family`), the episodes are those scenarios, env i playing scenarios i, i + n, ..."""
    if scenarios is not None:
        episodes = len(scenarios)
    if episodes < 1:
        raise ValueError("episodes must be >= 1")
    num_envs = max(1, min(num_envs, episodes))
    quota = np.full(num_envs, episodes // num_envs)
    quota[: episodes % num_envs] += 1
    recorder = EpisodeRecorder(config) if social_metrics else None
    env = VectorArena(config, num_envs, seed=seed, on_episode_end=recorder.on_episode_end if recorder else None)
    if env.layout != policy.layout:
        raise ValueError(f"the model expects layout {policy.layout.name}, stage {config.arena.stage} "
                         f"gives {env.layout.name}; set arena.semantic_observation to match")
    obs, _ = env.reset()

    def load_next(i: int) -> bool:
        """Start env i's next given scenario, if it has one left (its episode number is done_count[i])."""
        k = i + int(done_count[i]) * num_envs
        if scenarios is None or k >= episodes:
            return False
        obs[i] = env.load_scenario(i, scenarios[k])
        return True

    done_count = np.zeros(num_envs, dtype=np.int64)
    for i in range(num_envs):
        load_next(i)
    if recorder is not None:
        for i, world in enumerate(env.worlds):
            recorder.start(i, world)
    social: list[RunMetrics] = []
    results: list[dict] = []
    steps = 0
    started = time.perf_counter()
    while (done_count < quota).any():
        actions = policy.greedy(obs)
        obs, _, terminated, truncated, infos = env.step(actions)
        steps += num_envs
        ev = infos["events"]
        finished = recorder.stepped(env.worlds, ev, terminated | truncated) if recorder is not None else {}
        for i in np.flatnonzero(terminated | truncated).tolist():
            if done_count[i] < quota[i]:
                if i in finished:
                    social.append(finished[i])
                results.append({
                    "success": bool(ev["goal"][i]), "collision": bool(ev["collision"][i]),
                    "timeout": bool(ev["timeout"][i]), "return": float(infos["episode_return"][i]),
                    "length": int(infos["episode_length"][i]),
                    "human_steps": int(infos["episode_human_violations"][i]),
                    "avoidable_steps": int(infos["episode_avoidable_human_violations"][i]),
                    "robot_steps": int(infos["episode_robot_violations"][i]),
                    "had_human": bool(infos["episode_human_violations"][i] > 0),
                })
                done_count[i] += 1
                if load_next(i) and recorder is not None:
                    recorder.start(i, env.worlds[i])
    n = len(results)
    successes = sum(r["success"] for r in results)
    low, high = wilson_interval(successes, n)
    return GreedyResult(
        stage=config.arena.stage, episodes=n, successes=successes, success_rate=successes / n,
        success_low=low, success_high=high,
        collision_rate=sum(r["collision"] for r in results) / n,
        timeout_rate=sum(r["timeout"] for r in results) / n,
        human_violation_steps_per_episode=sum(r["human_steps"] for r in results) / n,
        avoidable_human_steps_per_episode=sum(r["avoidable_steps"] for r in results) / n,
        robot_violation_steps_per_episode=sum(r["robot_steps"] for r in results) / n,
        episodes_with_human_violation=sum(r["had_human"] for r in results) / n,
        mean_return=float(np.mean([r["return"] for r in results])),
        mean_length=float(np.mean([r["length"] for r in results])),
        env_steps=steps, seconds=time.perf_counter() - started,
        metrics=aggregate("greedy", social).to_dict() if recorder is not None else {}, family=family,
    )


def model_config(policy: Policy, stage: str | None, overrides: list[str]) -> Config:
    """The config to play a loaded model with: its training config (a note on stderr for keys this version
    no longer knows) without its variety ranges (common/arena/variety.py), on `stage` (None: the model's
    own; a curriculum model's is `semantic`), with its observation layout, and `overrides`
    (SECTION.FIELD=VALUE) on top; raises ConfigError for a bad one."""
    meta = policy.metadata
    config, dropped = Config.from_stored(meta["config"]) if isinstance(meta.get("config"), dict) else (Config(), [])
    if dropped:
        print(f"note: the model's stored config has keys this version no longer knows, ignored: "
              f"{', '.join(dropped)}", file=sys.stderr)
    config.arena = without_variety(config.arena)
    config.arena.stage = stage or (meta.get("stage") if meta.get("stage") in STAGES else "semantic")
    config.arena.semantic_observation = policy.layout.semantic
    return apply_overrides(config, overrides).validate()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m learner.greedy_eval",
        description="Greedy (epsilon 0) evaluation of a trained model on seeded simulator episodes.",
    )
    parser.add_argument("--model", required=True, help="model file (model.pt of a run, or models/*.pt)")
    parser.add_argument("--stage", choices=STAGES, help="stage to evaluate on (default: the model's own)")
    parser.add_argument("--family", choices=FAMILIES, metavar="NAME",
                        help=f"play a scenario family's seeded scenarios instead ({', '.join(FAMILIES)})")
    parser.add_argument("--episodes", type=int, default=100, help="episodes (with --family: its first N scenarios)")
    parser.add_argument("--seed", type=int, default=12345)
    parser.add_argument("--num-envs", type=int, default=10)
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                        help="config override on top of the model's training config (repeatable)")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    try:
        policy = Policy.from_model_file(args.model)
        config = model_config(policy, args.stage, args.overrides)
        scenarios = None
        if args.family:
            if args.stage:
                raise ValueError("give --stage or --family, not both (a family's scenarios are its own)")
            config.arena.timeout_s = config.evaluation.time_limit_s  # as long as a run of deploy.evaluate
            scenarios = family_scenarios(config, args.family, args.episodes)
        result = evaluate_greedy(policy, config, args.episodes, args.seed, args.num_envs, social_metrics=True,
                                 scenarios=scenarios, family=args.family or "")
    except (OSError, ValueError, ConfigError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json_line(asdict(result)), end="")  # strict JSON: undefined metrics (no people) are null
    else:
        print(f"{result.family or result.stage}: success {result.successes}/{result.episodes} = "
              f"{result.success_rate:.1%} (95% CI {result.success_low:.1%}-{result.success_high:.1%}), "
              f"collisions {result.collision_rate:.1%}, "
              f"timeouts {result.timeout_rate:.1%}, human-violation steps/episode "
              f"{result.human_violation_steps_per_episode:.2f} ({result.avoidable_human_steps_per_episode:.2f} with "
              f"the goal outside the human's zone), robot-violation steps/episode "
              f"{result.robot_violation_steps_per_episode:.2f}, mean return {result.mean_return:.1f}, "
              f"mean length {result.mean_length:.0f} steps ({result.seconds:.1f} s)")
        print(social_line(result.metrics))
    return 0


def social_line(metrics: dict) -> str:
    """The social-navigation metrics of a `GreedyResult.metrics` in one line (docs/metrics.md)."""
    means, hits = metrics["means"], metrics["collisions_per_run"]

    def mean(name: str, unit: str = "", scale: float = 1.0) -> str:
        m = means[name]
        return "n/a" if not m["n"] else f"{scale * m['mean']:.2f}{unit}"

    return (f"SPL {mean('spl')}, distance to people min {mean('min_human_clearance', ' m')} mean "
            f"{mean('mean_human_clearance', ' m')}, time in the intimate/personal/social zone "
            f"{mean('intimate_share', ' %', 100)} / {mean('personal_share', ' %', 100)} / "
            f"{mean('social_share', ' %', 100)}, min time to collision {mean('min_time_to_collision', ' s')}, "
            f"collisions/episode: {', '.join(f'{label} {hits[f]:.2f}' for f, label in CONTACT_LABELS.items())}; "
            f"path irregularity {mean('path_irregularity', ' rad/m')}, jerk "
            f"{mean('mean_jerk', ' m/s^3')}, time not moving {mean('time_not_moving', ' s')}")


if __name__ == "__main__":
    sys.exit(main())
