"""The traditional navigation stack: a global A* plan on the pre-built static map, followed by DWA.

As the Turtlebot3 navigation stack the paper compared against:

- the map is made before the run from the static world only (`GlobalPlanner.from_scenario`);
- the global planner runs at the start, every `replan_period_s`, and at once when the path ahead is
  blocked (a laser point within the robot's radius of the path in the next `blocked_distance`);
  replans mark the laser's current hits on a copy of the map (the costmap's obstacle layer), and fall
  back to the static map alone when those hits close every way (a crowd is transient, walls are not);
- DWA (`deploy/baselines/dwa.py`) follows the path: its goal is the point `lookahead` metres along the path
  beyond the robot's projection on it (the final goal once that is closer), and it avoids whatever the
  laser sees (moving obstacles, humans, robots);
- no path on the static map (the goal walled in, or inside an obstacle) ends the run cleanly with
  status "no path", as the paper's navigation stack shut down.

The per-step geometry (the projection on the path, the path ahead, the blocked test, the frame changes) is
compiled with the arithmetic of the numpy code it replaced (issue 18; tests/deploy/test_nav_kernel.py).

Localization: the stack is given the robot's pose in the map frame. Through the bridge that is the
bridge's odometry (`odom`, starting at the scenario's start pose, with its drift): the real stack would
correct drift with AMCL on the same pre-built map; here the drift is small (1-2 %) and the choice is
stated in the results.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from common.config import Config, DwaConfig, NavConfig
from deploy.baselines.dwa import DWAPlanner, scan_to_points
from deploy.baselines.global_planner import GlobalPlanner, PlanResult


@dataclass(frozen=True)
class NavCommand:
    v: float
    w: float
    status: str  # "goal", "ok", "recovery" (from DWA), "no path" (the run fails)
    reason: str = ""  # the planner's reason for "no path"


class NavStack:
    """Global plan + DWA. Call `start(pose, goal)` once per run, then `step(...)` every control period."""

    def __init__(self, cfg: NavConfig, dwa_cfg: DwaConfig, global_planner: GlobalPlanner, robot_radius: float,
                 range_max: float = 3.5, laser_x: float = 0.0):
        self.cfg = cfg
        self.static_map = global_planner
        self.local = DWAPlanner(dwa_cfg, robot_radius, range_max, laser_x)
        self.robot_radius = robot_radius
        self.range_max = range_max
        self.laser_x = laser_x  # [m] the laser ahead of the centre (arena.laser_offset_x)
        self.path = np.empty((0, 2))
        self.progress = 0  # index of the path segment the robot is on
        self.goal: tuple[float, float] | None = None
        self.last_plan_time = -math.inf
        self.failed: PlanResult | None = None

    @classmethod
    def from_scenario(cls, config: Config, scenario) -> NavStack:
        """The stack for one scenario: the pre-built map of its static obstacles."""
        nav = config.nav
        gp = GlobalPlanner.from_scenario(scenario, nav.grid_resolution, config.arena.robot_radius, nav.inflation,
                                         nav.inflation_cost)
        return cls(nav, config.dwa, gp, config.arena.robot_radius, config.arena.range_max, config.arena.laser_offset_x)

    # ---- planning ------------------------------------------------------------------------------
    def start(self, pose: tuple[float, float, float], goal: tuple[float, float], now: float = 0.0) -> PlanResult:
        """Plan the first path on the static map; a failure here fails the run ("no path")."""
        self.goal = (float(goal[0]), float(goal[1]))
        result = self.static_map.plan(pose[:2], self.goal)
        self.last_plan_time = now
        if not result.ok:
            self.failed = result
            self.path = np.empty((0, 2))
            return result
        self.failed = None
        self._set_path(result.path)
        return result

    def _set_path(self, path: np.ndarray) -> None:
        self.path = path
        self.progress = 0

    def replan(self, pose: tuple[float, float, float], map_points: np.ndarray, now: float) -> PlanResult:
        """Plan again with the laser's hits marked; the static map alone if that finds nothing."""
        self.last_plan_time = now
        marked = self.static_map.with_points(map_points, self.cfg.laser_obstacle_radius)
        result = marked.plan(pose[:2], self.goal)
        if not result.ok:
            result = self.static_map.plan(pose[:2], self.goal)
        if result.ok:
            self._set_path(result.path)
        else:
            self.failed = result
        return result

    def _blocked(self, pose: tuple[float, float, float], map_points: np.ndarray) -> bool:
        """A laser point within the robot's radius of the path over the next `blocked_distance`."""
        if not len(map_points) or len(self.path) < 2:
            return False
        ahead = self._path_ahead(pose, self.cfg.blocked_distance)
        return len(ahead) >= 2 and _near_polyline(ahead, map_points, self.robot_radius)

    # ---- following -----------------------------------------------------------------------------
    def _path_ahead(self, pose: tuple[float, float, float], distance: float) -> np.ndarray:
        """The path from the robot's projection on for `distance` metres (a polyline)."""
        if not len(self.path):
            raise RuntimeError("NavStack has no path to follow (start() failed or was not called)")
        k, x, y = _project(self.path, self.progress, float(pose[0]), float(pose[1]))
        self.progress = k
        return _along(self.path, k, x, y, float(distance))

    def local_goal(self, pose: tuple[float, float, float]) -> tuple[float, float]:
        """The lookahead point on the path (map frame)."""
        ahead = self._path_ahead(pose, self.cfg.lookahead)
        return float(ahead[-1, 0]), float(ahead[-1, 1])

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
        points = scan_to_points(ranges, angles, self.range_max, self.laser_x)
        map_points = _to_world(points, float(pose[0]), float(pose[1]), float(pose[2]))
        since = now - self.last_plan_time
        # Blocked paths replan at once, but at most twice per period (a human standing on the path
        # would otherwise trigger a replan every step).
        if since >= self.cfg.replan_period_s or (since >= 0.5 * self.cfg.replan_period_s
                                                 and self._blocked(pose, map_points)):
            result = self.replan(pose, map_points, now)
            if not result.ok:
                return NavCommand(0.0, 0.0, "no path", result.reason)
        target = self.local_goal(pose)
        d = self.local.decide(ranges, angles, _to_robot(pose, target), velocity)
        at_goal = math.hypot(pose[0] - self.goal[0], pose[1] - self.goal[1]) <= self.local.cfg.goal_tolerance
        if d.status == "goal" and not at_goal:
            # At the lookahead point but not at the goal (the path ended short): aim at the goal itself.
            d = self.local.decide(ranges, angles, _to_robot(pose, self.goal), velocity)
        return NavCommand(d.v, d.w, d.status)


# ---- compiled geometry: common.geometry's and the numpy stack's arithmetic, operation for operation --------
# (tests/deploy/test_nav_kernel.py replays nav runs through the numpy stack and this one: the same commands
# and paths bit for bit).


@njit(cache=True)
def _to_world(points: np.ndarray, x: float, y: float, theta: float) -> np.ndarray:
    """Robot-frame points (P, 2) of a robot at (x, y, theta) in the world (`to_world_frame`)."""
    c, s = math.cos(theta), math.sin(theta)
    out = np.empty_like(points)
    for m in range(len(points)):
        out[m, 0] = x + c * points[m, 0] - s * points[m, 1]
        out[m, 1] = y + s * points[m, 0] + c * points[m, 1]
    return out


@njit(cache=True)
def _robot_frame(x: float, y: float, theta: float, px: float, py: float) -> tuple[float, float]:
    """One world point seen from the pose (x, y, theta) (`point_to_robot_frame`)."""
    dx, dy = px - x, py - y
    c, s = math.cos(theta), math.sin(theta)
    return c * dx + s * dy, -s * dx + c * dy


def _to_robot(pose: tuple[float, float, float], point: tuple[float, float]) -> tuple[float, float]:
    return _robot_frame(float(pose[0]), float(pose[1]), float(pose[2]), float(point[0]), float(point[1]))


@njit(cache=True)
def _project(path: np.ndarray, progress: int, x: float, y: float) -> tuple[int, float, float]:
    """The nearest point (x', y') of `path` (K, 2) to (x, y) from segment `progress` on, and its segment: the
    first segment nearer by more than 1e-9 than all before it (progress only moves forward)."""
    best_k, best_x, best_y, best_d = progress, path[progress, 0], path[progress, 1], np.inf
    for k in range(progress, len(path) - 1):
        ax, ay = path[k, 0], path[k, 1]
        abx, aby = path[k + 1, 0] - ax, path[k + 1, 1] - ay
        along = (x - ax) * abx + (y - ay) * aby
        t = min(max(along / max(abx * abx + aby * aby, 1e-12), 0.0), 1.0)
        px, py = ax + t * abx, ay + t * aby
        d = math.hypot(x - px, y - py)
        if d < best_d - 1e-9:
            best_k, best_x, best_y, best_d = k, px, py, d
    return best_k, best_x, best_y


@njit(cache=True)
def _along(path: np.ndarray, k: int, x: float, y: float, distance: float) -> np.ndarray:
    """The polyline from (x, y) on segment k of `path` along the path for `distance` metres."""
    out = np.empty((len(path) - k + 1, 2))
    out[0, 0], out[0, 1] = x, y
    n = 1
    left = distance
    for m in range(k + 1, len(path)):
        qx, qy = path[m, 0], path[m, 1]
        seg = math.hypot(qx - x, qy - y)
        if seg >= left:
            scale = left / max(seg, 1e-12)
            out[n, 0], out[n, 1] = x + (qx - x) * scale, y + (qy - y) * scale
            return out[: n + 1].copy()
        out[n, 0], out[n, 1] = qx, qy
        n += 1
        left -= seg
        x, y = qx, qy
    return out[:n].copy()


@njit(cache=True)
def _near_polyline(line: np.ndarray, points: np.ndarray, radius: float) -> bool:
    """Some point (P, 2) within `radius` of the polyline (K, 2)."""
    for s in range(len(line) - 1):
        ax, ay = line[s, 0], line[s, 1]
        abx, aby = line[s + 1, 0] - ax, line[s + 1, 1] - ay
        for m in range(len(points)):
            px, py = points[m, 0], points[m, 1]
            t = min(max(((px - ax) * abx + (py - ay) * aby) / max(abx * abx + aby * aby, 1e-12), 0.0), 1.0)
            if math.hypot(ax + t * abx - px, ay + t * aby - py) < radius:
                return True
    return False
