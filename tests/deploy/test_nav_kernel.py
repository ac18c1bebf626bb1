"""The compiled navigation stack steps as the numpy one did: the same commands, paths and progress.

`ReferenceNavStack` is `NavStack` as it was before issue 18's compiled following (`_project`, `_along`,
`_near_polyline`, `_to_world`, `_robot_frame`), planning on `ReferencePlanner` (the pure-Python A*) and
deciding with `NumpyDwaPlanner` (the numpy DWA): the whole stack before, the reference here and the
"before" of `bench/nav_speed.py`. The recorded runs are real: every step's inputs while nav drives seeded
crowd and semantic cases in the simulator.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from common.arena.scenario import Scenario
from common.config import Config
from common.geometry import point_to_robot_frame, to_world_frame
from deploy.baselines.controllers import NavController
from deploy.baselines.nav import NavCommand, NavStack, _to_robot, _to_world
from deploy.control.controller import Command, Sensed
from deploy.evaluation.direct import run_direct
from deploy.evaluation.protocol import seeded_protocol
from tests.deploy.test_dwa_kernel import NumpyDwaPlanner, numpy_scan_to_points
from tests.deploy.test_global_planner import ReferencePlanner


class ReferenceNavStack(NavStack):
    """The numpy navigation stack (see the module docstring)."""

    @classmethod
    def from_scenario(cls, config: Config, scenario) -> ReferenceNavStack:
        stack = super().from_scenario(config, scenario)
        m = stack.static_map
        stack.static_map = ReferencePlanner(m.distance, m.origin, m.resolution, m.robot_radius, m.inflation,
                                            m.inflation_cost)
        a = config.arena
        stack.local = NumpyDwaPlanner(config.dwa, a.robot_radius, a.range_max, a.laser_offset_x)
        return stack

    def _blocked(self, pose: tuple[float, float, float], map_points: np.ndarray) -> bool:
        """A laser point within the robot's radius of the path over the next `blocked_distance`."""
        if not len(map_points) or len(self.path) < 2:
            return False
        ahead = self._path_ahead(pose, self.cfg.blocked_distance)
        if len(ahead) < 2:
            return False
        a = ahead[:-1][:, None, :]
        b = ahead[1:][:, None, :]
        p = map_points[None, :, :]
        ab = b - a
        t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
        d = np.hypot(*(a + t[..., None] * ab - p).transpose(2, 0, 1))
        return bool((d < self.robot_radius).any())

    def _project(self, xy: np.ndarray) -> tuple[int, np.ndarray]:
        """The nearest point on the path from the current segment on (progress only moves forward)."""
        best_k, best_p, best_d = self.progress, self.path[self.progress], math.inf
        # Every remaining segment at once; then the first that is nearer by more than 1e-9 than all before it.
        a, b = self.path[self.progress:-1], self.path[self.progress + 1:]
        ab = b - a
        along = (xy - a)[:, 0] * ab[:, 0] + (xy - a)[:, 1] * ab[:, 1]
        t = np.clip(along / np.maximum(ab[:, 0] * ab[:, 0] + ab[:, 1] * ab[:, 1], 1e-12), 0.0, 1.0)
        p = a + t[:, None] * ab
        d = np.hypot(xy[0] - p[:, 0], xy[1] - p[:, 1])
        for i, di in enumerate(d.tolist()):
            if di < best_d - 1e-9:
                best_k, best_p, best_d = self.progress + i, p[i], di
        return best_k, best_p

    def _path_ahead(self, pose: tuple[float, float, float], distance: float) -> np.ndarray:
        """The path from the robot's projection on for `distance` metres (a polyline)."""
        xy = np.array(pose[:2], dtype=np.float64)
        k, p = self._project(xy)
        self.progress = k
        points = [p]
        left = distance
        prev = p
        for q in self.path[k + 1:]:
            seg = float(np.hypot(*(q - prev)))
            if seg >= left:
                points.append(prev + (q - prev) * (left / max(seg, 1e-12)))
                return np.asarray(points)
            points.append(q)
            left -= seg
            prev = q
        return np.asarray(points)

    def step(self, pose: tuple[float, float, float], velocity: tuple[float, float], ranges: np.ndarray,
             angles: np.ndarray, now: float, goal: tuple[float, float] | None = None) -> NavCommand:
        """One control step. `pose` in the map frame, `velocity` the current (v, w), the laser scan,
        `now` the simulated time [s]; `goal` (map frame) when it moved (a new marker estimate far
        from the old one triggers a replan)."""
        if goal is not None and (self.goal is None or math.hypot(goal[0] - self.goal[0], goal[1] - self.goal[1]) > 0.1):
            self.start(pose, goal, now)
        if self.goal is None:
            raise RuntimeError("NavStack.step before start()")
        if self.failed is not None:
            return NavCommand(0.0, 0.0, "no path", self.failed.reason)
        points = numpy_scan_to_points(ranges, angles, self.range_max, self.laser_x)
        map_points = to_world_frame(np.array([pose], dtype=np.float64), points[None])[0]
        since = now - self.last_plan_time
        # Blocked paths replan at once, but at most twice per period (a human standing on the path
        # would otherwise trigger a replan every step).
        if since >= self.cfg.replan_period_s or (since >= 0.5 * self.cfg.replan_period_s
                                                 and self._blocked(pose, map_points)):
            result = self.replan(pose, map_points, now)
            if not result.ok:
                return NavCommand(0.0, 0.0, "no path", result.reason)
        target = self.local_goal(pose)
        d = self.local.decide(ranges, angles, point_to_robot_frame(pose, target), velocity)
        at_goal = math.hypot(pose[0] - self.goal[0], pose[1] - self.goal[1]) <= self.local.cfg.goal_tolerance
        if d.status == "goal" and not at_goal:
            # At the lookahead point but not at the goal (the path ended short): aim at the goal itself.
            d = self.local.decide(ranges, angles, point_to_robot_frame(pose, self.goal), velocity)
        return NavCommand(d.v, d.w, d.status)


class _RecordingNav(NavController):
    """The nav controller, keeping every run's scenario and each step's inputs."""

    def __init__(self, config: Config, into: list):
        super().__init__(config)
        self.into = into

    def start(self, scenario: Scenario, pose: tuple[float, float, float]) -> None:
        super().start(scenario, pose)
        self.into.append((scenario, []))

    def act(self, s: Sensed) -> Command:
        self.into[-1][1].append((s.pose, s.velocity, np.array(s.ranges, copy=True), np.array(s.angles, copy=True),
                                 s.now, s.goal))
        return super().act(s)


def record_runs(config: Config, families: list[str], scenarios: int, seconds: float) -> list[tuple]:
    """(scenario, [(pose, velocity, ranges, angles, now, goal) per step]) of nav driving the first `scenarios`
    seeded cases of each family for up to `seconds` of simulated time each."""
    config.evaluation.time_limit_s = seconds
    runs: list[tuple] = []
    for case in seeded_protocol(config, families, scenarios):
        run_direct(_RecordingNav(config, runs), case.scenario, config, case.case_id)
    return runs


def replay(stack: NavStack, steps: list[tuple]) -> list[tuple]:
    """Every step's command, path and progress when `stack` steps through a recorded run."""
    out = []
    for pose, velocity, ranges, angles, now, goal in steps:
        command = stack.step(pose, velocity, ranges, angles, now, goal=goal)
        out.append((command, stack.path.copy(), stack.progress, stack.last_plan_time))
    return out


def test_compiled_stack_steps_as_the_numpy_one_on_recorded_runs():
    config = Config()
    runs = record_runs(config, ["crowd", "semantic"], 2, 20.0)
    assert sum(len(steps) for _, steps in runs) > 200
    replans = 0
    for scenario, steps in runs:
        mine = replay(NavStack.from_scenario(config, scenario), steps)
        theirs = replay(ReferenceNavStack.from_scenario(config, scenario), steps)
        for (command, path, progress, planned), (ref_command, ref_path, ref_progress, ref_planned) in zip(
                mine, theirs, strict=True):
            assert command == ref_command
            np.testing.assert_array_equal(path, ref_path)
            assert (progress, planned) == (ref_progress, ref_planned)
        replans += len({planned for *_, planned in mine})
    assert replans > 10  # the runs replan, not only follow the first plan


def test_compiled_following_matches_the_numpy_one_on_random_paths():
    # Random polylines (repeated points, zero-length segments), poses near and far, every progress; the
    # frame changes.
    config = Config()
    rng = np.random.default_rng(9)
    new = NavStack.from_scenario(config, Scenario(size=4.0, obstacles=[], movers=[], robot_pose=(0.0, 0.0, 0.0),
                                                  goal=(1.0, 1.0)))
    ref = ReferenceNavStack.from_scenario(config, Scenario(size=4.0, obstacles=[], movers=[],
                                                           robot_pose=(0.0, 0.0, 0.0), goal=(1.0, 1.0)))
    for case in range(300):
        path = np.round(rng.uniform(-2.0, 2.0, (int(rng.integers(2, 8)), 2)), 1 + case % 2)
        pose = (*rng.uniform(-2.5, 2.5, 2), float(rng.uniform(-4.0, 4.0)))
        progress = int(rng.integers(0, len(path)))
        points = rng.uniform(-2.0, 2.0, (int(rng.integers(0, 50)), 2))
        for stack in (new, ref):
            stack.path, stack.progress = path, progress
        for distance in (0.0, 0.4, 0.6, 10.0):
            np.testing.assert_array_equal(new._path_ahead(pose, distance), ref._path_ahead(pose, distance))
            assert new.progress == ref.progress
        assert new._blocked(pose, points) == ref._blocked(pose, points)
        assert new.local_goal(pose) == ref.local_goal(pose)
        np.testing.assert_array_equal(_to_world(points, *pose), to_world_frame(np.array([pose]), points[None])[0])
        assert _to_robot(pose, tuple(path[0])) == point_to_robot_frame(pose, tuple(path[0]))


_BUILD_A_CONTROLLER = """
import json
from numba.core.registry import CPUDispatcher
from common.config import Config
from deploy.baselines import controllers, dwa, global_planner, nav
controllers.DwaController(Config())  # warms every kernel up
stats = {}
for module in (dwa, global_planner, nav):
    for name, kernel in vars(module).items():
        if isinstance(kernel, CPUDispatcher):
            stats[module.__name__ + "." + name] = [len(kernel.signatures), sum(kernel.stats.cache_misses.values()),
                                                   sum(kernel.stats.cache_hits.values())]
print(json.dumps(stats))
"""


def test_a_controller_loads_every_baseline_kernel_from_the_cache_when_built():
    # Building a controller runs every kernel once (before the bridge's lock-step starts). The first process
    # compiles what is not cached yet; a second one must find every kernel in the cache (next to the
    # modules, in __pycache__): no compilation at a planner's start.
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]))
    for _ in range(2):  # warm, then fresh
        out = subprocess.run([sys.executable, "-c", _BUILD_A_CONTROLLER], env=env, capture_output=True, text=True,
                             timeout=600, check=True)
    stats = json.loads(out.stdout.strip().splitlines()[-1])
    called = {f"deploy.baselines.{name}" for name in (
        "dwa._scan_points", "dwa._cell_points", "dwa._axis", "dwa._evaluate", "global_planner._costs",
        "global_planner._marked", "global_planner._astar", "global_planner._prune", "global_planner._path_cost",
        "nav._to_world", "nav._robot_frame", "nav._project", "nav._along", "nav._near_polyline")}
    assert called <= set(stats), stats  # the kernels the planners call from Python
    for name, (signatures, misses, hits) in stats.items():
        # One compiled signature each, loaded, none compiled; the rest run only inside other kernels.
        assert (signatures, misses, hits >= 1) == (1, 0, True) if name in called else signatures == 0, (name, stats)
