"""Dynamic Window Approach local planner (Fox, Burgard, Thrun 1997), compiled with numba.

The search happens in velocity space, one control period at a time:

1. Vs: the velocity limits (the agent's: |v| <= 0.15 m/s, |w| <= 1.5 rad/s).
2. Vd: the dynamic window, the velocities reachable within one control period from the current
   velocity given the acceleration limits.
3. Each (v, w) sample of Vs ∩ Vd is rolled out as a circular arc over `sim_time` (closed form), and
   the distance from every arc step to its nearest laser point taken: with steps 4 and 5, one compiled
   loop over all samples (`_evaluate`), the arithmetic of the numpy planner it replaced (issue 18) kept
   operation for operation, so that it decides the same to the bit (tests/deploy/test_dwa_kernel.py).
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


_TWO_PI = 2 * math.pi  # common.geometry's, for wrap_angle's arithmetic


def scan_to_points(ranges: np.ndarray, angles: np.ndarray, range_max: float, laser_x: float = 0.0) -> np.ndarray:
    """Laser ranges -> (P, 2) hit points in the robot frame, from the laser `laser_x` [m] ahead of the
    centre (`arena.laser_offset_x`); beams that read range_max (no hit), 0, NaN or infinity are dropped."""
    ranges, angles = _kernel_scan(ranges, angles)
    return _scan_points(ranges, angles, float(range_max), float(laser_x), np.inf)


def _kernel_scan(ranges: np.ndarray, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A scan as the kernels take it: flat, contiguous, writable float64 (one compiled signature, whatever
    the caller's arrays)."""
    ranges = np.asarray(ranges, dtype=np.float64)
    angles = np.asarray(angles, dtype=np.float64)
    if ranges.shape != angles.shape:
        raise ValueError(f"ranges {ranges.shape} and angles {angles.shape} differ in shape")
    ranges, angles = ranges.ravel(), angles.ravel()  # contiguous (a copy where they were not)
    return (ranges if ranges.flags.writeable else ranges.copy()), (angles if angles.flags.writeable else angles.copy())


@njit(cache=True)
def _is_hit(r: float, range_max: float) -> bool:
    """A beam that returned a hit: finite, in (0, range_max)."""
    return math.isfinite(r) and r < range_max - 1e-6 and r > 0.0


@njit(cache=True)
def _scan_points(ranges: np.ndarray, angles: np.ndarray, range_max: float, laser_x: float,
                 within_sq: float) -> np.ndarray:
    """The hits of a scan as points (P, 2) in the robot frame, those whose squared distance from the
    robot is below `within_sq`, in beam order."""
    points = np.empty((ranges.size, 2))
    n = 0
    for i in range(ranges.size):
        r = ranges[i]
        if _is_hit(r, range_max):
            x, y = laser_x + r * math.cos(angles[i]), r * math.sin(angles[i])
            if x * x + y * y < within_sq:
                points[n, 0], points[n, 1] = x, y
                n += 1
    return points[:n].copy()


@njit(cache=True)
def _cell_points(points: np.ndarray, within: float) -> np.ndarray:
    """One point per 1 cm cell, at the cell's centre, in the order of their first point: points (P, 2) all
    closer than `within` [m] to the robot; their cells are marked on a grid of that reach."""
    reach = int(math.ceil(within * 100.0)) + 1
    seen = np.zeros((2 * reach + 1, 2 * reach + 1), dtype=np.bool_)
    cells = np.empty_like(points)
    n = 0
    for m in range(len(points)):
        cx, cy = int(np.rint(points[m, 0] * 100.0)), int(np.rint(points[m, 1] * 100.0))
        if abs(cx) <= reach and abs(cy) <= reach:  # always, for points within reach (else kept as is)
            if seen[cx + reach, cy + reach]:
                continue
            seen[cx + reach, cy + reach] = True
        cells[n, 0], cells[n, 1] = cx / 100.0, cy / 100.0
        n += 1
    return cells[:n].copy()


@njit(cache=True)
def _axis(lo: float, hi: float, num: int) -> np.ndarray:
    """One axis of the window: `num` >= 2 samples spaced evenly over [lo, hi] (numpy's linspace, to the
    bit), the first one nearest 0 made 0 exactly when 0 is in [lo, hi]; the distinct values, ascending."""
    values = np.empty(num)
    div = num - 1
    delta = hi - lo
    step = delta / div
    for k in range(num):
        values[k] = (k * step if step != 0.0 else k / div * delta) + lo
    values[num - 1] = hi
    if lo <= 0.0 <= hi:
        nearest = 0
        for k in range(num):
            if abs(values[k]) < abs(values[nearest]):
                nearest = k
        values[nearest] = 0.0
    for k in range(1, num):  # insertion sort: linspace is ascending already, this only guards rounding
        x, m = values[k], k
        while m > 0 and values[m - 1] > x:
            values[m] = values[m - 1]
            m -= 1
        values[m] = x
    distinct = 1
    for k in range(1, num):
        if values[k] != values[distinct - 1]:
            values[distinct] = values[k]
            distinct += 1
    return values[:distinct].copy()


def beam_angles(num_beams: int = 360, angle_min: float = 0.0, angle_increment: float | None = None) -> np.ndarray:
    """The beam angles of a LaserScan (default: the project's 360 beams, beam 0 ahead, CCW)."""
    if angle_increment is None:
        angle_increment = 2.0 * math.pi / num_beams
    return angle_min + angle_increment * np.arange(num_beams, dtype=np.float64)


@njit(cache=True)
def _evaluate(vs: np.ndarray, ws: np.ndarray, times: np.ndarray, qx: np.ndarray, qy: np.ndarray,
              limits: np.ndarray, gx: float, gy: float, goal_distance: float) -> tuple[int, int, float]:
    """Steps 3-5 for every sample (vs[a], ws[b]) of the grid at once: (admissible count, index a * len(ws) + b
    of the best admissible sample (-1 if none), its score). `limits` is `DWAPlanner._limits`.

    Each sample's arc is rolled out in closed form, its clearance taken to the nearest point (qx, qy), its
    admissibility and score computed as the module docstring says, with the arithmetic of the numpy planner
    this replaced operation for operation: the choice and its score are the same bit for bit
    (tests/deploy/test_dwa_kernel.py). Of the clearances, a decision only looks at the arc's least (its
    score, capped beyond `cutoff`: robot radius + margin + clearance cap) and at the steps closer than the
    margin (its first collision). So each arc takes its least distance over the points that can lower it
    (a point at least the least so far, or cutoff, from the arc's bounding box cannot), and only an arc that
    comes within the margin looks at its steps one by one, to the points within the margin of its box."""
    radius, margin, period, lin_acc, ang_acc = limits[0], limits[1], limits[2], limits[3], limits[4]
    goal_tolerance, best_reach, cap, v_max = limits[5], limits[6], limits[7], limits[8]
    heading_w, clearance_w, velocity_w, progress_w = limits[9], limits[10], limits[11], limits[12]
    skip_sq = (radius + margin + cap + 1e-6 + 1e-9) ** 2  # the cutoff, with 1e-9 for rounding
    hit_sq = (radius + margin + 1e-6 + 1e-9) ** 2  # beyond, no step collides
    nv, nw, steps = vs.size, ws.size, times.size
    theta = np.empty((nw, steps))
    sin = np.empty((nw, steps))
    cos = np.empty((nw, steps))
    for b in range(nw):
        for k in range(steps):
            theta[b, k] = ws[b] * times[k]
            sin[b, k] = math.sin(theta[b, k])
            cos[b, k] = math.cos(theta[b, k])
    now_sq, closest_point = np.inf, 0
    for j in range(qx.size):
        if qx[j] * qx[j] + qy[j] * qy[j] < now_sq:
            now_sq, closest_point = qx[j] * qx[j] + qy[j] * qy[j], j
    clearance_now = math.sqrt(now_sq) - radius  # inf without points
    collide_radius = radius + margin
    reach_tolerance = max(goal_tolerance, 1e-3)
    px = np.empty(steps)
    py = np.empty(steps)
    nearest = np.empty(steps)
    count, best, best_score = 0, -1, -np.inf
    for a in range(nv):
        for b in range(nw):
            v, w = vs[a], ws[b]
            # The arc, and its bounding box.
            x_lo = y_lo = np.inf
            x_hi = y_hi = -np.inf
            for k in range(steps):
                if abs(w) < 1e-9:
                    px[k], py[k] = v * times[k], 0.0
                else:
                    px[k], py[k] = v / w * sin[b, k], v / w * (1.0 - cos[b, k])
                x_lo, x_hi = min(x_lo, px[k]), max(x_hi, px[k])
                y_lo, y_hi = min(y_lo, py[k]), max(y_hi, py[k])
            # The arc's least squared distance to a point (exact below the cutoff).
            least = np.inf
            for m in range(qx.size):  # the point closest to the robot first: it lowers the bound early
                j = closest_point if m == 0 else (m - 1 if m <= closest_point else m)
                qa, qb = qx[j], qy[j]
                gap_x = max(x_lo - qa, qa - x_hi, 0.0)
                gap_y = max(y_lo - qb, qb - y_hi, 0.0)
                gap = gap_x * gap_x + gap_y * gap_y
                if gap >= skip_sq or gap > least * (1.0 + 1e-9):
                    continue
                for k in range(steps):
                    dx, dy = px[k] - qa, py[k] - qb
                    least = min(least, dx * dx + dy * dy)
            lowest = math.sqrt(least) - radius  # the least clearance (sqrt and - are monotone)
            # Va: the first step inside the margin and closer than now; the robot must brake before it.
            first = steps
            if least < hit_sq:
                for k in range(steps):
                    nearest[k] = np.inf
                for j in range(qx.size):
                    qa, qb = qx[j], qy[j]
                    gap_x = max(x_lo - qa, qa - x_hi, 0.0)
                    gap_y = max(y_lo - qb, qb - y_hi, 0.0)
                    if gap_x * gap_x + gap_y * gap_y >= hit_sq:
                        continue
                    for k in range(steps):
                        dx, dy = px[k] - qa, py[k] - qb
                        nearest[k] = min(nearest[k], dx * dx + dy * dy)
                for k in range(steps):
                    if nearest[k] < hit_sq:
                        clearance = math.sqrt(nearest[k]) - radius
                        if clearance < margin and clearance < clearance_now - 1e-9:
                            first = k
                            break
            if first < steps:
                t_free = times[max(first - 1, 0)] if first > 0 else 0.0
            else:
                t_free = 1e6
            speed, turn = abs(v), abs(w)
            dist = speed * t_free
            ang = turn * t_free
            stop_dist = speed * period + speed * speed / (2.0 * lin_acc)
            stop_angle = turn * period + turn * turn / (2.0 * ang_acc)
            admissible = (stop_dist <= dist + 1e-12) and ((stop_angle <= ang + 1e-12) or (speed < 1e-9))
            admissible = admissible or (speed < 1e-9 and clearance_now > -collide_radius)
            if not admissible:
                continue
            count += 1
            # The least distance to the goal as the numpy planner took it, the least of every step's hypot:
            # hypot is faithful, so that step's squared distance is within a few ulps of the least.
            least_goal = np.inf
            for k in range(steps):
                dx, dy = gx - px[k], gy - py[k]
                least_goal = min(least_goal, dx * dx + dy * dy)
            closest = np.inf
            for k in range(steps):
                dx, dy = gx - px[k], gy - py[k]
                if dx * dx + dy * dy <= least_goal * (1.0 + 1e-12) + 1e-290:
                    closest = min(closest, math.hypot(dx, dy))
            progress = min(max((goal_distance - closest) / max(best_reach, 1e-9), -1.0), 1.0)
            clear = min(max(lowest - margin, 0.0), cap) / max(cap, 1e-9)
            forward = min(max(v / max(v_max, 1e-9), 0.0), 1.0)
            # The score with the best heading (1) bounds this sample's from above, rounding included (each
            # operation is monotone, the weights >= 0): below the best so far, it cannot win, and its
            # heading (atan2 and a modulo) is not needed.
            bound = heading_w * 1.0 + clearance_w * clear + velocity_w * forward
            if best >= 0 and bound + progress_w * progress < best_score:
                continue
            heading = 1.0
            if closest > reach_tolerance:
                to_goal = math.atan2(gy - py[steps - 1], gx - px[steps - 1]) - theta[b, steps - 1]
                heading = 1.0 - abs(math.pi - ((math.pi - to_goal) % _TWO_PI)) / math.pi
            score = heading_w * heading + clearance_w * clear + velocity_w * forward
            score = score + progress_w * progress
            if score > best_score or best < 0:
                best, best_score = a * nw + b, score
    return count, best, best_score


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
    def grid(self, velocity: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
        """The (v, w) samples of Vs ∩ Vd as a grid: its distinct linear and angular velocities, each
        ascending. The grid always contains the velocities closest to the current one and (when
        reachable) v = 0 and w = 0 exactly."""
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
        return _axis(v_lo, v_hi, c.linear_samples), _axis(w_lo, w_hi, c.angular_samples)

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
        vs, ws = self.grid(velocity)
        count, best, score = _evaluate(vs, ws, self.times, np.ascontiguousarray(points[:, 0]),
                                       np.ascontiguousarray(points[:, 1]), self._limits, gx, gy, goal_distance)
        if count == 0:
            return self._recovery(gx, gy, velocity)
        bv, bw = float(vs[best // len(ws)]), float(ws[best % len(ws)])
        if abs(bv) < 1e-3 and abs(bw) < 1e-3 and abs(float(velocity[0])) < 1e-3 and abs(float(velocity[1])) < 1e-3:
            # Stuck in a local minimum (standing, and standing still scores best): turn on the spot
            # towards the goal, as PythonRobotics' robot_stuck_flag does, instead of waiting forever.
            return self._recovery(gx, gy, velocity, count)
        return DwaDecision(bv, bw, "ok", count, score)

    def _nearby_points(self, scan_ranges: np.ndarray, angles: np.ndarray) -> np.ndarray:
        """The scan's hits within `relevant_range` (robot frame), one per 1 cm cell: (P, 2). Their order is
        no matter: the planner only takes least distances to them."""
        ranges, angles = _kernel_scan(scan_ranges, angles)
        # One point per 1 cm cell: close walls return many nearly identical hits.
        near = _scan_points(ranges, angles, self.range_max, self.laser_x, self.relevant_range**2)
        return _cell_points(near, self.relevant_range)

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
