"""Dynamic Window Approach local planner (Fox, Burgard, Thrun 1997), vectorized in numpy.

The search happens in velocity space, one control period at a time:

1. Vs: the velocity limits (the agent's: |v| <= 0.15 m/s, |w| <= 1.5 rad/s).
2. Vd: the dynamic window, the velocities reachable within one control period from the current
   velocity given the acceleration limits.
3. Each (v, w) sample of Vs ∩ Vd is rolled out as a circular arc over `sim_time`; all samples x
   all time steps are computed at once (closed-form arcs); the distance from every arc step to its
   nearest laser point is one compiled loop (`nearest_distances`), the planner's hot spot.
4. Va: a sample is admissible only if the robot can still brake before the first collision on its
   arc: Fox's |v| <= sqrt(2 dist(v, w) a_v) and |w| <= sqrt(2 angle(v, w) a_w), with one control
   period of travel at the commanded velocity added (the command holds until the next decision).
5. The admissible samples are scored with normalised terms in [0, 1], weighted:
   heading to the goal at the predicted pose (Fox's alpha), clearance along the arc (beta), forward
   speed (gamma) and the goal-distance reduction over the horizon (the ROS goal_distance_bias term,
   which stops the pure-heading planner from circling a goal it is already facing).
6. Recovery when nothing is admissible: brake and rotate in place towards the goal (the robot is a
   disc, so turning on the spot never sweeps into anything new).

Obstacles come from the laser scan only: every beam that returned a hit becomes a point in the
robot frame (the LaserScan convention: beam i at angle_min + i * angle_increment, CCW, 0 ahead).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from common.config import DwaConfig


@dataclass(frozen=True)
class DwaDecision:
    """One planning step's outcome: the command and why it was chosen."""

    v: float  # [m/s]
    w: float  # [rad/s]
    status: str  # "goal" (within tolerance, stop), "ok" (best admissible sample), "recovery"
    admissible: int  # number of admissible samples
    score: float  # best score, NaN when none


def scan_to_points(ranges: np.ndarray, angles: np.ndarray, range_max: float, laser_x: float = 0.0) -> np.ndarray:
    """Laser ranges -> (P, 2) hit points in the robot frame, from the laser `laser_x` [m] ahead of the
    centre (`arena.laser_offset_x`); beams that read range_max (no hit), 0, NaN or infinity are dropped."""
    ranges = np.asarray(ranges, dtype=np.float64)
    angles = np.asarray(angles, dtype=np.float64)
    if ranges.shape != angles.shape:
        raise ValueError(f"ranges {ranges.shape} and angles {angles.shape} differ in shape")
    hit = np.isfinite(ranges) & (ranges < range_max - 1e-6) & (ranges > 0.0)
    r = ranges[hit]
    a = angles[hit]
    return np.stack([laser_x + r * np.cos(a), r * np.sin(a)], axis=1)


def beam_angles(num_beams: int = 360, angle_min: float = 0.0, angle_increment: float | None = None) -> np.ndarray:
    """The beam angles of a LaserScan (default: the project's 360 beams, beam 0 ahead, CCW)."""
    if angle_increment is None:
        angle_increment = 2.0 * math.pi / num_beams
    return angle_min + angle_increment * np.arange(num_beams, dtype=np.float64)


# `_nearby_points`' 1 cm cells as one integer key: each cell index (|index| < 2^20, i.e. +-10 km) shifted by
# _CELL_OFFSET into [0, _CELL_SPAN).
_CELL_OFFSET = 1 << 20
_CELL_SPAN = 1 << 21
_TWO_PI = 2 * math.pi  # common.geometry's, for wrap_angle's arithmetic


@njit(cache=True)
def _nearest_distances(px: np.ndarray, py: np.ndarray, qx: np.ndarray, qy: np.ndarray) -> np.ndarray:
    # One pass over all poses per point: the inner loop carries no reduction, so it can vectorize.
    best = np.full(px.size, np.inf)
    for j in range(qx.size):
        a, b = qx[j], qy[j]
        for k in range(px.size):
            dx = px[k] - a
            dy = py[k] - b
            best[k] = min(best[k], dx * dx + dy * dy)
    return np.sqrt(best)


@njit(cache=True)
def _evaluate(v: np.ndarray, w: np.ndarray, times: np.ndarray, qx: np.ndarray, qy: np.ndarray, limits: np.ndarray,
              gx: float, gy: float, goal_distance: float) -> tuple[int, int, float]:
    """Steps 3-5 for every (v, w) sample at once: (admissible count, index of the best admissible sample
    (-1 if none), its score). `limits` is `DWAPlanner._limits`. Each sample's arc is rolled out in closed
    form, its clearance taken at every step to the nearest point (qx, qy), its admissibility and score
    computed as the module docstring says; the arithmetic is that of the numpy planner it replaced,
    operation for operation, so the choice is the same bit for bit (tests/deploy/test_dwa_kernel.py)."""
    radius, margin, period, lin_acc, ang_acc = limits[0], limits[1], limits[2], limits[3], limits[4]
    goal_tolerance, best_reach, cap, v_max = limits[5], limits[6], limits[7], limits[8]
    heading_w, clearance_w, velocity_w, progress_w = limits[9], limits[10], limits[11], limits[12]
    n, steps = v.size, times.size
    px = np.empty(n * steps)
    py = np.empty(n * steps)
    theta = np.empty(n * steps)
    for i in range(n):
        straight = abs(w[i]) < 1e-9
        for k in range(steps):
            t = times[k]
            th = w[i] * t
            theta[i * steps + k] = th
            if straight:
                px[i * steps + k] = v[i] * t
                py[i * steps + k] = 0.0
            else:
                px[i * steps + k] = v[i] / w[i] * math.sin(th)
                py[i * steps + k] = v[i] / w[i] * (1.0 - math.cos(th))
    # The nearest point of every step: one pass over all steps per point (the inner loop vectorizes).
    nearest = np.full(n * steps, np.inf)
    now_sq = np.inf
    for j in range(qx.size):
        a, b = qx[j], qy[j]
        now_sq = min(now_sq, a * a + b * b)
        for k in range(n * steps):
            dx = px[k] - a
            dy = py[k] - b
            nearest[k] = min(nearest[k], dx * dx + dy * dy)
    clearance_now = math.sqrt(now_sq) - radius if qx.size else np.inf
    collide_radius = radius + margin
    reach_tolerance = max(goal_tolerance, 1e-3)
    count, best, best_score = 0, -1, -np.inf
    for i in range(n):
        # Va: the first step inside the margin and closer than now; the robot must brake before it.
        first = steps
        lowest = np.inf  # the arc's least clearance
        closest = np.inf  # the arc's least distance to the goal
        for k in range(steps):
            clearance = math.sqrt(nearest[i * steps + k]) - radius if qx.size else np.inf
            if first == steps and clearance < margin and clearance < clearance_now - 1e-9:
                first = k
            lowest = min(lowest, clearance)
            closest = min(closest, math.hypot(gx - px[i * steps + k], gy - py[i * steps + k]))
        if first < steps:
            t_free = times[max(first - 1, 0)] if first > 0 else 0.0
        else:
            t_free = 1e6
        speed, turn = abs(v[i]), abs(w[i])
        dist = speed * t_free
        ang = turn * t_free
        stop_dist = speed * period + speed * speed / (2.0 * lin_acc)
        stop_angle = turn * period + turn * turn / (2.0 * ang_acc)
        admissible = (stop_dist <= dist + 1e-12) and ((stop_angle <= ang + 1e-12) or (speed < 1e-9))
        admissible = admissible or (speed < 1e-9 and clearance_now > -collide_radius)
        if not admissible:
            continue
        count += 1
        end = i * steps + steps - 1
        to_goal = math.atan2(gy - py[end], gx - px[end]) - theta[end]
        heading = 1.0 - abs(math.pi - ((math.pi - to_goal) % _TWO_PI)) / math.pi
        if closest <= reach_tolerance:
            heading = 1.0
        progress = min(max((goal_distance - closest) / max(best_reach, 1e-9), -1.0), 1.0)
        clear = min(max(lowest - margin, 0.0), cap) / max(cap, 1e-9)
        forward = min(max(v[i] / max(v_max, 1e-9), 0.0), 1.0)
        score = heading_w * heading + clearance_w * clear + velocity_w * forward
        score = score + progress_w * progress
        if score > best_score or best < 0:
            best, best_score = i, score
    return count, best, best_score


def nearest_distances(x: np.ndarray, y: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Distance from every pose (x, y) (arrays of one shape) to the nearest of `points` (P, 2), inf
    where P == 0: the DWA step's hot spot, about 12x faster than the numpy matrix product it replaced
    (docs/benchmarks.md, "Evaluation speed")."""
    px = np.ascontiguousarray(x, dtype=np.float64).ravel()
    py = np.ascontiguousarray(y, dtype=np.float64).ravel()
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    qx, qy = np.ascontiguousarray(points[:, 0]), np.ascontiguousarray(points[:, 1])
    return _nearest_distances(px, py, qx, qy).reshape(np.shape(x))


class DWAPlanner:
    """The DWA local planner. Stateless between calls except for the sample grid it precomputes.

    Example::

        planner = DWAPlanner(DwaConfig(), robot_radius=0.11)
        decision = planner.decide(scan, beam_angles(), goal_xy_in_robot_frame, (v_now, w_now))
    """

    def __init__(self, cfg: DwaConfig, robot_radius: float, range_max: float = 3.5, laser_x: float = 0.0):
        if cfg.linear_samples < 2 or cfg.angular_samples < 2:
            raise ValueError("dwa.linear_samples and dwa.angular_samples must be >= 2")
        if cfg.sim_dt <= 0 or cfg.sim_time < cfg.sim_dt or cfg.control_rate_hz <= 0:
            raise ValueError("dwa.sim_dt > 0, dwa.sim_time >= sim_dt and dwa.control_rate_hz > 0 are required")
        if cfg.min_linear_velocity > cfg.max_linear_velocity or cfg.max_angular_velocity <= 0:
            raise ValueError("dwa velocity limits are inconsistent")
        self.cfg = cfg
        self.robot_radius = float(robot_radius)
        self.range_max = float(range_max)
        self.laser_x = float(laser_x)  # [m] the laser ahead of the centre (arena.laser_offset_x)
        self.period = 1.0 / cfg.control_rate_hz
        steps = int(round(cfg.sim_time / cfg.sim_dt))
        self.times = cfg.sim_dt * np.arange(1, steps + 1, dtype=np.float64)  # (T,)
        # Obstacles farther than this cannot touch any arc nor change its (capped) clearance score.
        max_reach = max(abs(cfg.max_linear_velocity), abs(cfg.min_linear_velocity)) * cfg.sim_time
        self.relevant_range = max_reach + self.robot_radius + cfg.safety_margin + cfg.clearance_cap
        # `_evaluate`'s limits, in its order.
        best_reach = max(abs(cfg.max_linear_velocity), abs(cfg.min_linear_velocity)) * float(self.times[-1])
        self._limits = np.array([self.robot_radius, cfg.safety_margin, self.period, cfg.linear_acceleration,
                                 cfg.angular_acceleration, cfg.goal_tolerance, best_reach, cfg.clearance_cap,
                                 cfg.max_linear_velocity, cfg.heading_weight, cfg.clearance_weight,
                                 cfg.velocity_weight, cfg.progress_weight], dtype=np.float64)

    # ---- the window -----------------------------------------------------------------------
    def window(self, velocity: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
        """The (v, w) samples of Vs ∩ Vd, flattened to two (N,) arrays. The grid always contains
        the velocities closest to the current one and (when reachable) v = 0 and w = 0 exactly."""
        c = self.cfg
        v0, w0 = float(velocity[0]), float(velocity[1])
        dv = c.linear_acceleration * self.period
        dw = c.angular_acceleration * self.period
        v_lo = max(c.min_linear_velocity, v0 - dv)
        v_hi = min(c.max_linear_velocity, v0 + dv)
        w_lo = max(-c.max_angular_velocity, w0 - dw)
        w_hi = min(c.max_angular_velocity, w0 + dw)
        if v_lo > v_hi:  # current velocity outside the limits (e.g. pushed): come back as fast as allowed
            v_lo = v_hi = min(max(v0, c.min_linear_velocity), c.max_linear_velocity)
        if w_lo > w_hi:
            w_lo = w_hi = min(max(w0, -c.max_angular_velocity), c.max_angular_velocity)
        vs = np.linspace(v_lo, v_hi, c.linear_samples)
        ws = np.linspace(w_lo, w_hi, c.angular_samples)
        if v_lo <= 0.0 <= v_hi:
            vs[np.argmin(np.abs(vs))] = 0.0
        if w_lo <= 0.0 <= w_hi:
            ws[np.argmin(np.abs(ws))] = 0.0
        vs, ws = np.unique(vs), np.unique(ws)
        return np.repeat(vs, len(ws)), np.tile(ws, len(vs))  # the (v, w) grid, v-major

    def decide(self, scan_ranges: np.ndarray, angles: np.ndarray, goal: tuple[float, float],
               velocity: tuple[float, float]) -> DwaDecision:
        """One control step: the (v, w) command and why. `goal` is (x, y) in the robot frame [m],
        `velocity` the current (v, w). Non-finite goal or velocity raise ValueError."""
        c = self.cfg
        gx, gy = float(goal[0]), float(goal[1])
        if not (math.isfinite(gx) and math.isfinite(gy)):
            raise ValueError(f"goal must be finite, got {goal!r}")
        if not all(math.isfinite(float(x)) for x in velocity):
            raise ValueError(f"velocity must be finite, got {velocity!r}")
        goal_distance = math.hypot(gx, gy)
        if goal_distance <= c.goal_tolerance:
            return DwaDecision(0.0, 0.0, "goal", 0, float("nan"))

        points = self._nearby_points(scan_ranges, angles)
        v, w = self.window(velocity)
        count, best, score = _evaluate(v, w, self.times, np.ascontiguousarray(points[:, 0]),
                                       np.ascontiguousarray(points[:, 1]), self._limits, gx, gy, goal_distance)
        if count == 0:
            return self._recovery(gx, gy, velocity)
        bv, bw = float(v[best]), float(w[best])
        if abs(bv) < 1e-3 and abs(bw) < 1e-3 and abs(float(velocity[0])) < 1e-3 and abs(float(velocity[1])) < 1e-3:
            # Stuck in a local minimum (standing, and standing still scores best): turn on the spot
            # towards the goal, as PythonRobotics' robot_stuck_flag does, instead of waiting forever.
            return self._recovery(gx, gy, velocity, count)
        return DwaDecision(bv, bw, "ok", count, score)

    def _nearby_points(self, scan_ranges: np.ndarray, angles: np.ndarray) -> np.ndarray:
        """The scan's hits within `relevant_range` (robot frame), one per 1 cm cell: (P, 2)."""
        points = scan_to_points(scan_ranges, angles, self.range_max, self.laser_x)
        if not len(points):
            return points
        near = np.einsum("ij,ij->i", points, points) < self.relevant_range**2
        # One point per 1 cm cell: close walls return many nearly identical hits. The cells are
        # deduplicated by one integer key per cell (sorted like the rows (x, y), which np.unique's
        # axis=0 does ten times slower).
        cells = np.round(points[near] * 100.0).astype(np.int64) + _CELL_OFFSET
        keys = np.unique(cells[:, 0] * _CELL_SPAN + cells[:, 1])
        cells = np.stack([keys // _CELL_SPAN, keys % _CELL_SPAN], axis=1) - _CELL_OFFSET
        return cells.astype(np.float64) / 100.0

    def _recovery(self, gx: float, gy: float, velocity: tuple[float, float], admissible: int = 0) -> DwaDecision:
        """Nothing admissible (or stuck): brake as hard as allowed and turn on the spot towards the
        goal, no faster than the angular acceleration allows from the current turn rate."""
        c = self.cfg
        v0, w0 = float(velocity[0]), float(velocity[1])
        v = math.copysign(max(abs(v0) - c.linear_acceleration * self.period, 0.0), v0)
        direction = math.copysign(1.0, math.atan2(gy, gx) or 1.0)
        w = w0 + direction * c.angular_acceleration * self.period
        w = min(max(w, -c.max_angular_velocity), c.max_angular_velocity)
        return DwaDecision(v, w, "recovery", admissible, float("nan"))
