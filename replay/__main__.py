"""`python -m replay`: the central replay service of a run (see replay/service.py for the keys).

    python -m replay --run-id RUN --run-dir runs/RUN --connect tcp/HOST:PORT --credentials runs/RUN/credentials.json
                     [--config run.toml] [--set replay.capacity=200000]

It logs in to the learner's router as the `replay` role (common/trust.py) with the run's credentials.

Storage lives in `replay.storage_dir` (default `<run-dir>/replay`); restarting with the same storage
reopens it and carries on. Stops on SIGINT/SIGTERM or a stop message on `control/stop`.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading

from common.cli import ConfigFlag, add_common_arguments, add_config_flags, config_from_args
from common.config import ConfigError
from common.transport import install_signal_handlers
from replay.buffer import ReplayStorageError
from replay.service import serve, storage_dir_for

# `--run-dir runs/x` is `--set learner.run_dir="runs/x"`: the run folder the learner writes, shared
RUN_DIR_FLAG = ConfigFlag("--run-dir", "learner.run_dir", str, "DIR",
                          "the run folder; storage goes to DIR/replay unless replay.storage_dir is set")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m replay", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_config_flags(parser, (RUN_DIR_FLAG,))
    parser.add_argument("--log-period", metavar="S", type=float, default=5.0, help="seconds between progress lines")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    add_common_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s",
                        stream=sys.stderr)
    config = config_from_args(args)
    stop = threading.Event()
    install_signal_handlers(stop)
    try:
        storage = storage_dir_for(config)
        serve(config, storage, stop, log_period_s=args.log_period)
    except (ConfigError, ReplayStorageError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
