"""The start-up every deploy process shares: its log lines, and for the processes on a robot's topics
(`python -m deploy.bridge`, `deploy.agent`, `deploy.planner`) their robot options and their Config.

    parser = robot_parser("python -m deploy.agent", "Drive a Turtlebot3 ...")
    parser.add_argument(...)                               # the process's own options
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    config = robot_config(args, listen=False, arena={"stage": args.stage})

The robot options: the common ones (`common.cli`: --config, --set, --connect, --listen, --run-id),
`--namespace` as the robot namespace (bridge.robot_namespace; it replaces common.cli's key namespace),
`--cmd-vel-type` (bridge.cmd_vel_type) and `--log-level`.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys

from common.cli import add_common_arguments, config_from_args
from common.config import Config, with_robot_endpoint
from deploy.ros.messages import CMD_VEL_TYPES

LOG_FORMAT = "%(asctime)s %(name)s %(levelname)s %(message)s"


def setup_logging(level: str) -> None:
    """Log lines at `level` (a Python level name, any case) to stderr, in the deploy processes' format."""
    logging.basicConfig(level=level.upper(), format=LOG_FORMAT, stream=sys.stderr)


def robot_parser(prog: str, description: str) -> argparse.ArgumentParser:
    """A parser with the robot options (see the module docstring); the process adds its own after."""
    parser = argparse.ArgumentParser(prog=prog, description=description, conflict_handler="resolve")
    add_common_arguments(parser)
    robot = parser.add_argument_group("the robot")
    robot.add_argument("--namespace", dest="robot_namespace", metavar="NS", default=None,
                       help="robot namespace: keys NS/scan, NS/cmd_vel, ... (bridge.robot_namespace; default none)")
    robot.add_argument("--cmd-vel-type", choices=tuple(CMD_VEL_TYPES), default=None,
                       help="velocity command type (bridge.cmd_vel_type; Jazzy's bring-up uses TwistStamped)")
    parser.add_argument("--log-level", default="INFO", help="Python log level")
    return parser


def robot_config(args: argparse.Namespace, *, listen: bool, arena: dict | None = None,
                 bridge: dict | None = None) -> Config:
    """The process's Config: the common options, then its own `arena` and `bridge` changes (field ->
    value; None leaves the field as configured), the robot flags, and the robot's endpoint (the bridge
    listens, the others connect: `common.config.with_robot_endpoint`). A bad config exits with code 2."""
    config = config_from_args(args)
    bridge = {**(bridge or {}), "robot_namespace": args.robot_namespace, "cmd_vel_type": args.cmd_vel_type}
    arena_changes = {k: v for k, v in (arena or {}).items() if v is not None}
    bridge_changes = {k: v for k, v in bridge.items() if v is not None}
    config = dataclasses.replace(config, arena=dataclasses.replace(config.arena, **arena_changes),
                                 bridge=dataclasses.replace(config.bridge, **bridge_changes))
    return with_robot_endpoint(config, listen=listen)
