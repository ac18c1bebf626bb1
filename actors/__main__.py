"""`python -m actors`: one actor process of a training run (see actors/actor.py).

    python -m actors --run-id RUN --actor-index 0 --num-actors 2 --connect tcp/127.0.0.1:7447 \\
        --credentials runs/RUN/credentials.json [--config run.toml] [--set actor.num_envs=16] [--stage static]
        [--seed 0]
        [--view | --save FILE.rrd | --web | --view-connect URL --view-recording-id ID]

The actor plays the run's current phase (stage, reward overrides, seed) as the learner announces it on
`control/phase`, asked at start-up; `--stage` and the config's rewards apply until a phase is heard.

`--view-connect`/`--view-recording-id` are what the learner gives actor 0 under `python -m learner --view`:
env 0 is logged into the learner's viewer, in the same recording as the training dashboards.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading

from actors.actor import actor_name, run_actor
from common.cli import (
    ConfigFlag,
    add_common_arguments,
    add_config_flags,
    add_view_arguments,
    config_from_args,
    view_requested,
)
from common.config import ConfigError
from common.keys import Keys
from common.transport import install_signal_handlers

# `--stage dynamic` is `--set arena.stage="dynamic"`
STAGE_FLAG = ConfigFlag("--stage", "arena.stage", str, None,
                        "arena stage while the learner announces no phase of its run")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m actors",
        description="Step a batch of arenas with the shared policy (epsilon-greedy), send n-step chunks to the "
                    "replay service, follow the learner's weights, publish episode results and stats. "
                    "Stops on SIGINT/SIGTERM or control/stop.",
    )
    parser.add_argument("--actor-index", type=int, default=0, help="this actor's index, 0..num-actors-1")
    parser.add_argument("--num-actors", type=int, default=1, help="actors in the run (for the Ape-X epsilon)")
    add_config_flags(parser, (STAGE_FLAG,))
    parser.add_argument("--seed", type=int, default=None,
                        help="seed of the env batch and exploration (default: fresh entropy)")
    parser.add_argument("--actor-id", default=None, help="id for keys and liveliness (default actor-<index>)")
    parser.add_argument("--max-env-steps", type=int, default=0, help="stop after this many env steps (0 = never)")
    parser.add_argument("--log-level", default="INFO", help="Python log level (default INFO)")
    add_common_arguments(parser)
    add_view_arguments(parser)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=getattr(logging, str(args.log_level).upper(), logging.INFO),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    config = config_from_args(args)
    if not config.zenoh.run_id:
        print("error: a run id is needed (--run-id or zenoh.run_id)", file=sys.stderr)
        return 2
    if not 0 <= args.actor_index < max(1, args.num_actors):
        print(f"error: --actor-index {args.actor_index} outside 0..{args.num_actors - 1}", file=sys.stderr)
        return 2
    if args.seed is None:
        import secrets

        seed = secrets.randbits(31)
    else:
        seed = args.seed
    try:
        keys = Keys(config.zenoh.namespace, config.zenoh.run_id)
        keys.alive_of("actor", args.actor_id or actor_name(args.actor_index))  # a valid key chunk, or exit 2
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()
    install_signal_handlers(stop)
    actor_id = args.actor_id or actor_name(args.actor_index)
    view = None
    if view_requested(args):
        from common.view import ViewError, view_from_args  # rerun is imported only when a view is asked for

        try:
            view = view_from_args(args, config.view, default_path=f"{actor_id}.rrd", name=actor_id)
        except ViewError as e:  # the view is an extra: train without it rather than not at all
            logging.getLogger("actors").warning("no view: %s", e)
    try:
        result = run_actor(config, args.actor_index, args.num_actors, seed=seed, stop=stop,
                           actor_id=args.actor_id, max_env_steps=args.max_env_steps,
                           view_recording=view.recording if view is not None else None)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    finally:
        if view is not None:
            view.close()
    logging.getLogger("actors").info("done: %s", result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
