"""The classic baselines as controllers (`deploy.control.controller`): DWA alone and the navigation stack.

| kind  | sees                                              | does |
|-------|---------------------------------------------------|------|
| `dwa` | laser scan, odometry, the goal (marker)           | `DWAPlanner` straight to the goal, map-free |
| `nav` | the same + the pre-built map of the static world  | `NavStack`: A* on the map, DWA along the path |
"""

from __future__ import annotations

import numpy as np

from common.arena.scenario import Scenario
from common.config import Config
from common.geometry import point_to_robot_frame
from deploy.baselines.dwa import DWAPlanner, beam_angles
from deploy.baselines.nav import NavStack
from deploy.control.controller import Command, Sensed

CLASSIC_KINDS = ("dwa", "nav")

_warm = False  # this process has run every kernel once


def warm_up(config: Config) -> None:
    """Run every compiled kernel of the classic planners once in this process, on a small made-up
    situation (an empty arena, a wall of laser hits half a metre around): numba compiles them (about 13 s
    of CPU after an edit of deploy/baselines) or loads them from its cache (about 0.15 s). Controllers
    are built before the bridge's lock-step starts (`deploy.control.planner.make_controller`), so their
    first control step is not the one that waits for it."""
    global _warm
    if _warm:
        return
    scenario = Scenario(size=4.0, obstacles=[], movers=[], robot_pose=(-1.0, 0.0, 0.0), goal=(1.0, 0.5))
    stack = NavStack.from_scenario(config, scenario)
    ranges = np.full(config.arena.num_beams, 0.5)
    for now in (0.0, 0.6, 1.2):  # the first plan, the blocked test, a replan with the hits marked
        stack.step(scenario.robot_pose, (0.05, 0.1), ranges, beam_angles(config.arena.num_beams), now,
                   goal=scenario.goal)
    _warm = True


class DwaController:
    """DWA alone: the goal in the robot frame, obstacles from the laser."""

    name = "dwa"

    def __init__(self, config: Config):
        warm_up(config)
        self.config = config
        self.planner = DWAPlanner(config.dwa, config.arena.robot_radius, config.arena.range_max,
                                  config.arena.laser_offset_x)

    def start(self, scenario: Scenario, pose: tuple[float, float, float]) -> None:
        del scenario, pose  # map-free: nothing to prepare

    def act(self, s: Sensed) -> Command:
        d = self.planner.decide(s.ranges, s.angles, point_to_robot_frame(s.pose, s.goal), s.velocity)
        return Command(d.v, d.w, d.status)


class NavController:
    """The traditional stack (global planner on the static map + DWA)."""

    name = "nav"

    def __init__(self, config: Config):
        warm_up(config)
        self.config = config
        self.stack: NavStack | None = None

    def start(self, scenario: Scenario, pose: tuple[float, float, float]) -> None:
        """Build the pre-built map of the scenario's static world; the first `act` plans to its goal."""
        del pose
        self.stack = NavStack.from_scenario(self.config, scenario)

    def act(self, s: Sensed) -> Command:
        if self.stack is None:
            raise RuntimeError("NavController.act before start()")
        c = self.stack.step(s.pose, s.velocity, s.ranges, s.angles, s.now, goal=s.goal)
        return Command(c.v, c.w, c.status, c.reason)
