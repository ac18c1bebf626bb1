"""`python -m learner`: distributed DQN training over zenoh (see learner/train.py)."""

from __future__ import annotations

import argparse
import sys

from common.cli import ARENA_WORLD_FLAGS, ConfigFlag, add_common_arguments, add_config_flags, add_view_arguments
from common.config import CURRICULUM, CURRICULUM_STAGES, STAGES

EXAMPLES = """\
examples:
  python -m learner --stage static --max-minutes 20
      replay + one actor per CPU core as children, train until the success bound or 20 minutes
  python -m learner --stage curriculum --actors-per-core 2
      one network (semantic layout) through static -> dynamic -> semantic
  python -m learner --stage static --num-actors 2 --max-env-steps 20000 --run-dir runs/smoke \\
      --set replay.capacity=20000 --set actor.num_envs=4
      a short smoke run
  python -m learner --resume runs/smoke
      continue a run (e.g. after SIGKILL): networks, optimizer, counters, epsilon schedule restored
  python -m learner --stage semantic --view [--save run.rrd | --web]
      show actor 0's first arena and the training dashboards in Rerun (a native viewer where there is
      a desktop, else <run_dir>/view.rrd; --web serves the web viewer on 127.0.0.1:9090)
  python -m learner --no-spawn --listen tcp/127.0.0.1:7447 --run-id myrun
      attach to `python -m replay --run-id myrun --connect tcp/127.0.0.1:7447 ...` and actors started
      elsewhere with the same --run-id and --connect

The run folder gets config.toml, checkpoints/, model.pt, metrics.jsonl, episodes.jsonl and logs/.
Ctrl-C stops every child, writes a final checkpoint and model.pt, and exits 0.
exit codes: 0 the run ended (bound, limit, Ctrl-C); 2 nothing started: a setting out of its range, a run
folder that cannot be written, an --init-model that is no model, nothing to --resume; 1 the run could not
go on: a child failing again and again (its reason and log named), or a full disk (the last good
checkpoint named; a damaged newest checkpoint is set aside by --resume, which takes the one before).
"""

# Shorthands for config fields: `--max-minutes 30` is `--set learner.max_minutes=30`.
CONFIG_FLAGS = (
    ConfigFlag("--actors-per-core", "learner.actors_per_core", int, "N", "actor processes per CPU core"),
    ConfigFlag("--num-actors", "learner.num_actors", int, "N", "actor processes in total; 0 = --actors-per-core"),
    ConfigFlag("--max-env-steps", "learner.max_env_steps", int, "N",
               "stop after this many env steps of all actors together (0 = no limit)"),
    ConfigFlag("--max-minutes", "learner.max_minutes", float, "M",
               "stop after M minutes of wall time, counting earlier sessions of a resumed run (0 = no limit)"),
    ConfigFlag("--run-dir", "learner.run_dir", str, "DIR", "run folder (empty: runs/<stage>-<time>)"),
    ConfigFlag("--device", "learner.device", str, "cpu|cuda", "where the learner trains"),
    ConfigFlag("--init-model", "learner.init_model", str, "MODEL",
               "start the network (and its target) from a trained model of the same observation layout, "
               "e.g. a dynamic run from models/static.pt"),
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m learner",
        description="Train the ARENA2D DQN navigation agent: a replay service, N actor processes and this "
        "learner, all talking over zenoh.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    run = parser.add_argument_group("the run")
    run.add_argument("--stage", choices=[*STAGES, CURRICULUM], default=None,
                     help="training stage (default: arena.stage of the config, i.e. static); curriculum: "
                          f"{', '.join(CURRICULUM_STAGES)} in turn")
    add_config_flags(parser, CONFIG_FLAGS + ARENA_WORLD_FLAGS, run)
    run.add_argument("--no-spawn", action="store_true",
                     help="do not start replay and actors; attach to ones started elsewhere")
    run.add_argument("--resume", default=None, metavar="RUN_DIR",
                     help="continue the run in RUN_DIR from its newest checkpoint")
    run.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    add_common_arguments(parser)
    add_view_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from learner.train import train  # after parsing, so --help is quick

    return train(args)


if __name__ == "__main__":
    sys.exit(main())
