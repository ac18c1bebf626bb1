"""Classic planners as controllers, the in-process ("direct") run loop, and the planner process.

Controllers (`make_controller`) turn what the robot senses into a velocity command every control
period (10 Hz, as the agent):

| kind    | sees                                              | does |
|---------|---------------------------------------------------|------|
| `dwa`   | laser scan, odometry, the goal (marker)           | `DWAPlanner` straight to the goal, map-free |
| `nav`   | the same + the pre-built map of the static world  | `NavStack`: A* on the map, DWA along the path |
| `model` | the agent's observation (laser, goal, semantics)  | greedy DQN policy, the action table's (v, w) |

`Sensed` is what a controller gets: poses are in the map frame. Through the bridge the pose is the
start pose composed with the bridge's odometry (the stack's localization, see `deploy/nav.py`); the
goal is the marker's estimate, tracked in the odom frame between detections as the agent's packer
does. In the direct mode (`run_direct`, used by tests and by `deploy.evaluate --direct`) the same
controllers drive an in-process `ArenaWorld` with the same drive limits, wheel odometry, laser and
noise as the bridge, and the same 60 s limit.

`python -m deploy.planner --kind dwa|nav` is the planner PROCESS: it drives the bridge through the
same zenoh topics as `python -m deploy.agent` (scan, odom, marker/goal in; cmd_vel out).
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import math
import signal
import sys
import threading
import time
import zlib
from dataclasses import dataclass

import numpy as np

from common.arena.actions import ACTIONS
from common.arena.laser import cast_scan
from common.arena.noise import apply_noise
from common.arena.observation import layout_for
from common.arena.scenario import Scenario
from common.arena.world import ArenaWorld
from common.config import Config
from deploy.dwa import DWAPlanner, beam_angles
from deploy.metrics import Trajectory
from deploy.nav import NavStack
from deploy.robot import DiffDrive, DriveLimits, WheelOdometry

log = logging.getLogger("deploy.planner")

CLASSIC_KINDS = ("dwa", "nav")


@dataclass
class Sensed:
    """One control step's inputs (map frame)."""

    now: float  # [s] simulated time since the run started
    pose: tuple[float, float, float]  # estimated (x, y, theta)
    velocity: tuple[float, float]  # measured (v, w)
    ranges: np.ndarray  # (B,) laser ranges, beam i at angles[i]
    angles: np.ndarray  # (B,)
    goal: tuple[float, float]  # goal estimate (x, y)
    human: tuple[float, float] | None = None  # (clearance, angle) of the nearest human, model only
    robot: tuple[float, float] | None = None


@dataclass(frozen=True)
class Command:
    v: float
    w: float
    status: str  # "ok", "goal", "recovery", "no path" (ends the run as an error)
    reason: str = ""


class DwaController:
    """DWA alone: the goal in the robot frame, obstacles from the laser."""

    name = "dwa"

    def __init__(self, config: Config):
        self.config = config
        self.planner = DWAPlanner(config.dwa, config.arena.robot_radius, config.arena.range_max)

    def start(self, scenario: Scenario, pose: tuple[float, float, float]) -> None:
        del scenario, pose  # map-free: nothing to prepare

    def act(self, s: Sensed) -> Command:
        x, y, th = s.pose
        dx, dy = s.goal[0] - x, s.goal[1] - y
        c, sn = math.cos(th), math.sin(th)
        d = self.planner.decide(s.ranges, s.angles, (c * dx + sn * dy, -sn * dx + c * dy), s.velocity)
        return Command(d.v, d.w, d.status)


class NavController:
    """The traditional stack (global planner on the static map + DWA)."""

    name = "nav"

    def __init__(self, config: Config):
        self.config = config
        self.stack: NavStack | None = None

    def start(self, scenario: Scenario, pose: tuple[float, float, float]) -> None:
        self.stack = NavStack.from_scenario(self.config, scenario)
        self.stack.start(pose, scenario.goal, 0.0)

    def act(self, s: Sensed) -> Command:
        if self.stack is None:
            raise RuntimeError("NavController.act before start()")
        c = self.stack.step(s.pose, s.velocity, s.ranges, s.angles, s.now, goal=s.goal)
        return Command(c.v, c.w, c.status, c.reason)


class ModelController:
    """A trained DQN model, greedy (for the direct mode; through the bridge it is `deploy.agent`)."""

    def __init__(self, config: Config, path: str):
        from common.policy import Policy  # torch only where a model is evaluated

        self.config = config
        self.policy = Policy.from_model_file(path)
        self.layout = self.policy.layout
        self.name = path

    def start(self, scenario: Scenario, pose: tuple[float, float, float]) -> None:
        del scenario, pose

    def act(self, s: Sensed) -> Command:
        x, y, th = s.pose
        dx, dy = s.goal[0] - x, s.goal[1] - y
        angle = math.atan2(dy, dx) - th
        angle = math.atan2(math.sin(angle), math.cos(angle))
        ranges = np.clip(np.asarray(s.ranges, dtype=np.float32), self.config.arena.range_min,
                         self.config.arena.range_max)
        obs = self.layout.pack(ranges, math.hypot(dx, dy), angle, human=s.human, robot=s.robot)
        action = int(self.policy.greedy(obs[None])[0])
        return Command(ACTIONS[action].v, ACTIONS[action].w, "ok")


def make_controller(planner: str, config: Config):
    """`dwa`, `nav`, or a model file path."""
    if planner == "dwa":
        return DwaController(config)
    if planner == "nav":
        return NavController(config)
    return ModelController(config, planner)


def compose(start: tuple[float, float, float], odom: tuple[float, float, float]) -> tuple[float, float, float]:
    """The map pose of an odometry pose whose frame origin is `start` (odom starts at 0, 0, 0)."""
    sx, sy, st = start
    ox, oy, ot = odom
    c, s = math.cos(st), math.sin(st)
    th = st + ot
    return sx + c * ox - s * oy, sy + s * ox + c * oy, math.atan2(math.sin(th), math.cos(th))


def case_seed(case_id: str, salt: int = 0) -> int:
    """A stable per-case seed (odometry drift, laser noise): the same for every planner."""
    return zlib.crc32(case_id.encode()) ^ (salt * 0x9E3779B1 & 0xFFFFFFFF)


def out_of_arena(xy: tuple[float, float], size: float) -> bool:
    half = size / 2
    return not (-half <= xy[0] <= half and -half <= xy[1] <= half)


def run_direct(controller, scenario: Scenario, config: Config, case_id: str = "case") -> Trajectory:
    """One run of `controller` in an in-process ArenaWorld (no zenoh): the fallback/test mode.

    Same loop as the bridge: the drive's velocity and acceleration limits, wheel odometry with drift
    (seeded from `case_id`, the same for every planner), the laser with `arena.noise`, control at
    `1 / arena.dt`, and the run ends at the goal, at `evaluation.time_limit_s`, outside the arena, or
    when the controller reports "no path".
    """
    arena = config.arena
    dt = arena.dt
    world = ArenaWorld(config, np.random.default_rng(0))
    world.load(copy.deepcopy(scenario))
    drive = DiffDrive(DriveLimits.from_config(config.bridge), config.bridge.watchdog_s)
    odom = WheelOdometry(config.bridge.odom_drift_linear, config.bridge.odom_drift_angular,
                         np.random.default_rng(case_seed(case_id, 1)))
    noise_rng = np.random.default_rng(case_seed(case_id, 2))
    angles = beam_angles(arena.num_beams)
    start = tuple(float(v) for v in scenario.robot_pose)
    controller.start(scenario, start)
    limit = config.evaluation.time_limit_s
    t_log, xy_log, contact_log, human_log, robot_log, theta_log = [], [], [], [], [], []
    outcome = "timeout"
    steps = int(round(limit / dt))
    for k in range(steps + 1):
        now = k * dt
        pose = world.robot_pose
        t_log.append(now)
        xy_log.append(pose[:2])
        theta_log.append(pose[2])
        contact_log.append(world.robot_in_collision())
        human = world.nearest("human")
        robot = world.nearest("robot")
        human_log.append(human[0])
        robot_log.append(robot[0])
        if world.goal_reached():
            outcome = "goal"
            break
        if out_of_arena(pose[:2], world.size):
            outcome = "left_arena"
            break
        if k == steps:
            break
        segments, circles = world.geometry()
        ranges = cast_scan(np.asarray(pose), segments, circles, arena.num_beams, arena.range_min, arena.range_max)
        ranges = apply_noise(ranges, arena.noise, noise_rng, arena.range_min, arena.range_max)
        sensed = Sensed(now=now, pose=compose(start, odom.pose), velocity=(odom.v, odom.w), ranges=ranges,
                        angles=angles, goal=world.goal,
                        human=human if human[0] < 10.0 else None, robot=robot if robot[0] < 10.0 else None)
        cmd = controller.act(sensed)
        if cmd.status == "no path":
            outcome = "no_path"
            break
        drive.command(cmd.v, cmd.w, now)
        v, w = drive.step(dt)
        world.advance(v, w, dt)
        odom.update(v, w, dt)
    return Trajectory(t=np.asarray(t_log), xy=np.asarray(xy_log), contact=np.asarray(contact_log),
                      human_clearance=np.asarray(human_log), robot_clearance=np.asarray(robot_log),
                      outcome=outcome, theta=np.asarray(theta_log))
