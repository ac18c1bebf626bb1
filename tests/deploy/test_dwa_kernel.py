"""DWA's compiled planner decides as the numpy planners before it did: the same commands and scores, bit for bit.

Two references, each the planner as it was: `NumpyDwaPlanner` before the compiled evaluation (issue 18's
second step: window, rollouts, admissibility and scores as numpy arrays, the clearances from the compiled
`nearest_distances`), and `MatrixDwaPlanner` before that (the clearance of every arc step as one (N*T, P)
matrix product, the rollout's trigonometry on every sample, the 1 cm cells deduplicated row-wise). They
are the "before" of `bench/dwa_speed.py`. The recorded situations are real: the scans, goals and
velocities `DWAPlanner.decide` receives while dwa and nav drive seeded `semantic` scenarios (moving humans
and robots) in the simulator.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from common.arena.scenario import Scenario
from common.config import Config
from common.geometry import wrap_angle
from deploy.baselines.controllers import DwaController, NavController
from deploy.baselines.dwa import DwaDecision, DWAPlanner, _cell_points, _scan_points, scan_to_points
from deploy.evaluation.direct import run_direct
from deploy.evaluation.protocol import seeded_protocol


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


def nearest_distances(x: np.ndarray, y: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Distance from every pose (x, y) (arrays of one shape) to the nearest of `points` (P, 2), inf
    where P == 0: the numpy planner's compiled distances (about 12x faster than the matrix product
    before them, docs/benchmarks.md, "Evaluation speed")."""
    px = np.ascontiguousarray(x, dtype=np.float64).ravel()
    py = np.ascontiguousarray(y, dtype=np.float64).ravel()
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    qx, qy = np.ascontiguousarray(points[:, 0]), np.ascontiguousarray(points[:, 1])
    return _nearest_distances(px, py, qx, qy).reshape(np.shape(x))


# The numpy planner's 1 cm cells as one integer key: each cell index (|index| < 2^20, i.e. +-10 km) shifted by
# _CELL_OFFSET into [0, _CELL_SPAN).
_CELL_OFFSET = 1 << 20
_CELL_SPAN = 1 << 21


def by_rows(points: np.ndarray) -> np.ndarray:
    """Points (P, 2) sorted by (x, y): the numpy planner's order."""
    return points[np.lexsort((points[:, 1], points[:, 0]))]


def numpy_scan_to_points(ranges: np.ndarray, angles: np.ndarray, range_max: float, laser_x: float = 0.0) -> np.ndarray:
    """`scan_to_points` as it was in numpy."""
    ranges = np.asarray(ranges, dtype=np.float64)
    angles = np.asarray(angles, dtype=np.float64)
    hit = np.isfinite(ranges) & (ranges < range_max - 1e-6) & (ranges > 0.0)
    r = ranges[hit]
    a = angles[hit]
    return np.stack([laser_x + r * np.cos(a), r * np.sin(a)], axis=1)


class NumpyDwaPlanner(DWAPlanner):
    """The numpy planner before the compiled evaluation (`_evaluate`, `_axis`, `_scan_points`, `_cell_points`):
    window, rollouts, clearances, admissibility and scores as numpy arrays, the distances compiled (the
    reference of the compiled planner)."""

    def window(self, velocity: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
        """The (v, w) samples of Vs ∩ Vd, flattened to two (N,) arrays, v-major."""
        c = self.cfg
        v0, w0 = float(velocity[0]), float(velocity[1])
        dv = c.linear_acceleration * self.period
        dw = c.angular_acceleration * self.period
        v_lo = max(c.min_linear_velocity, v0 - dv)
        v_hi = min(c.max_linear_velocity, v0 + dv)
        w_lo = max(-c.max_angular_velocity, w0 - dw)
        w_hi = min(c.max_angular_velocity, w0 + dw)
        if v_lo > v_hi:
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
        return np.repeat(vs, len(ws)), np.tile(ws, len(vs))

    def _nearby_points(self, scan_ranges: np.ndarray, angles: np.ndarray) -> np.ndarray:
        points = numpy_scan_to_points(scan_ranges, angles, self.range_max, self.laser_x)
        if not len(points):
            return points
        near = np.einsum("ij,ij->i", points, points) < self.relevant_range**2
        cells = np.round(points[near] * 100.0).astype(np.int64) + _CELL_OFFSET
        keys = np.unique(cells[:, 0] * _CELL_SPAN + cells[:, 1])
        cells = np.stack([keys // _CELL_SPAN, keys % _CELL_SPAN], axis=1) - _CELL_OFFSET
        return cells.astype(np.float64) / 100.0

    def rollout(self, v: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closed-form constant-velocity arcs from the robot frame origin: x, y, theta, each (N, T)."""
        t = self.times[None, :]
        # The window repeats each w once per v: the trigonometry is done per distinct w only.
        w_distinct, which = np.unique(w, return_inverse=True)
        theta_distinct = w_distinct[:, None] * t
        sin, cos = np.sin(theta_distinct)[which], np.cos(theta_distinct)[which]
        v = v[:, None]
        w = w[:, None]
        theta = theta_distinct[which]
        straight = np.abs(w) < 1e-9
        w_safe = np.where(straight, 1.0, w)
        x = np.where(straight, v * t, v / w_safe * sin)
        y = np.where(straight, 0.0, v / w_safe * (1.0 - cos))
        return x, y, theta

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
        x, y, theta = self.rollout(v, w)  # (N, T)
        clearance, clearance_now = self._clearances(x, y, points)
        admissible = self._admissible(v, w, clearance, clearance_now)
        count = int(admissible.sum())
        if count == 0:
            return self._recovery(gx, gy, velocity)
        score = self._scores(v, x, y, theta, clearance, (gx, gy), goal_distance)
        score = np.where(admissible, score, -np.inf)
        best = int(np.argmax(score))
        bv, bw = float(v[best]), float(w[best])
        if abs(bv) < 1e-3 and abs(bw) < 1e-3 and abs(float(velocity[0])) < 1e-3 and abs(float(velocity[1])) < 1e-3:
            # Stuck in a local minimum (standing, and standing still scores best): turn on the spot
            # towards the goal, as PythonRobotics' robot_stuck_flag does, instead of waiting forever.
            return self._recovery(gx, gy, velocity, count)
        return DwaDecision(bv, bw, "ok", count, float(score[best]))

    def _clearances(self, x: np.ndarray, y: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, float]:
        """Clearance (to the robot's disc) at every step of every arc, (N, T), and right now."""
        if not len(points):
            return np.full(x.shape, np.inf), math.inf
        clearance = nearest_distances(x, y, points) - self.robot_radius  # (N, T)
        clearance_now = float(np.sqrt(np.min(np.einsum("ij,ij->i", points, points)))) - self.robot_radius
        return clearance, clearance_now

    def _admissible(self, v: np.ndarray, w: np.ndarray, clearance: np.ndarray, clearance_now: float) -> np.ndarray:
        """(N,) bool: the arcs the robot can brake on before their first collision (Fox's admissibility)."""
        c = self.cfg
        collide_radius = self.robot_radius + c.safety_margin
        # First collision on each arc; a step only counts as a collision when it is inside the
        # margin AND closer than now, so a robot already inside its margin may still back away.
        margin = c.safety_margin
        hits = (clearance < margin) & (clearance < clearance_now - 1e-9)
        any_hit = hits.any(axis=1)
        first = np.where(any_hit, hits.argmax(axis=1), len(self.times))
        # Time to the last collision-free step (0 when the first step already collides).
        # Arcs that hit nothing within the horizon get a free time far beyond any braking need.
        t_free = np.where(any_hit, np.where(first > 0, self.times[np.maximum(first - 1, 0)], 0.0), 1e6)
        dist = np.abs(v) * t_free
        ang = np.abs(w) * t_free
        # Fox's v <= sqrt(2 dist a) says the robot can brake from v within dist. The command is held
        # for one control period before the next decision can brake, so that period's travel counts too:
        # v T + v^2 / (2 a) <= dist (the same for w and the angle swept before the collision).
        speed, turn = np.abs(v), np.abs(w)
        stop_dist = speed * self.period + speed * speed / (2.0 * c.linear_acceleration)
        stop_angle = turn * self.period + turn * turn / (2.0 * c.angular_acceleration)
        admissible = (stop_dist <= dist + 1e-12) & ((stop_angle <= ang + 1e-12) | (speed < 1e-9))
        # A pure rotation never sweeps the (circular) footprint into anything new.
        admissible |= (np.abs(v) < 1e-9) & (clearance_now > -collide_radius)
        return admissible

    def _scores(self, v: np.ndarray, x: np.ndarray, y: np.ndarray, theta: np.ndarray, clearance: np.ndarray,
                goal: tuple[float, float], goal_distance: float) -> np.ndarray:
        """(N,) the weighted sum of heading, clearance, velocity and progress of every arc."""
        c = self.cfg
        gx, gy = goal
        # Heading at the predicted end pose (Fox: 180 deg - |angle to goal|), normalised.
        ex, ey, eth = x[:, -1], y[:, -1], theta[:, -1]
        to_goal = np.arctan2(gy - ey, gx - ex) - eth
        heading = 1.0 - np.abs(wrap_angle(to_goal)) / math.pi
        goal_d = np.hypot(gx - x, gy - y)  # (N, T)
        reached = goal_d.min(axis=1) <= max(c.goal_tolerance, 1e-3)
        heading = np.where(reached, 1.0, heading)
        best_reach = max(abs(c.max_linear_velocity), abs(c.min_linear_velocity)) * float(self.times[-1])
        progress = np.clip((goal_distance - goal_d.min(axis=1)) / max(best_reach, 1e-9), -1.0, 1.0)
        clear = np.clip(np.min(clearance, axis=1) - c.safety_margin, 0.0, c.clearance_cap) / max(c.clearance_cap, 1e-9)
        speed = np.clip(v / max(c.max_linear_velocity, 1e-9), 0.0, 1.0)
        score = c.heading_weight * heading + c.clearance_weight * clear + c.velocity_weight * speed
        return score + c.progress_weight * progress


class MatrixDwaPlanner(NumpyDwaPlanner):
    """The numpy planner before the compiled distances (the reference, see the module docstring)."""

    def rollout(self, v: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = self.times[None, :]
        v = v[:, None]
        w = w[:, None]
        theta = w * t
        straight = np.abs(w) < 1e-9
        w_safe = np.where(straight, 1.0, w)
        x = np.where(straight, v * t, v / w_safe * np.sin(theta))
        y = np.where(straight, 0.0, v / w_safe * (1.0 - np.cos(theta)))
        return x, y, theta

    def _nearby_points(self, scan_ranges: np.ndarray, angles: np.ndarray) -> np.ndarray:
        points = numpy_scan_to_points(scan_ranges, angles, self.range_max, self.laser_x)
        if len(points):
            near = np.einsum("ij,ij->i", points, points) < self.relevant_range**2
            points = np.unique(np.round(points[near] * 100.0), axis=0) / 100.0 if near.any() else points[near]
        return points

    def _clearances(self, x: np.ndarray, y: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, float]:
        if not len(points):
            return np.full(x.shape, np.inf), math.inf
        now = float(np.sqrt(np.min(np.einsum("ij,ij->i", points, points)))) - self.robot_radius
        return matrix_distances(x, y, points) - self.robot_radius, now


def matrix_distances(x: np.ndarray, y: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Nearest-point distances as one matrix product, |a - b|^2 = |a|^2 + |b|^2 - 2 a.b."""
    poses = np.stack([x.ravel(), y.ravel()], axis=1)
    sq = (poses * poses).sum(axis=1)[:, None] + (points * points).sum(axis=1)[None, :] - 2.0 * poses @ points.T
    return np.sqrt(np.maximum(sq.min(axis=1), 0.0)).reshape(x.shape)


class _Recording(DWAPlanner):
    """A DWAPlanner that keeps every (scan, angles, goal, velocity) it is asked to decide on."""

    def __init__(self, planner: DWAPlanner, into: list):
        super().__init__(planner.cfg, planner.robot_radius, planner.range_max, planner.laser_x)
        self.into = into

    def decide(self, scan_ranges, angles, goal, velocity):
        self.into.append((np.array(scan_ranges, copy=True), np.array(angles, copy=True),
                          tuple(float(g) for g in goal), tuple(float(u) for u in velocity)))
        return super().decide(scan_ranges, angles, goal, velocity)


class _RecordingNav(NavController):
    def __init__(self, config: Config, into: list):
        super().__init__(config)
        self.into = into

    def start(self, scenario: Scenario, pose: tuple[float, float, float]) -> None:
        super().start(scenario, pose)
        self.stack.local = _Recording(self.stack.local, self.into)


def record_situations(config: Config, scenarios: int, seconds: float) -> list[tuple]:
    """The decide() inputs of dwa and nav driving the first `scenarios` seeded semantic cases for up to
    `seconds` of simulated time each."""
    config.evaluation.time_limit_s = seconds
    out: list[tuple] = []
    for case in seeded_protocol(config, ["semantic"], scenarios):
        dwa = DwaController(config)
        dwa.planner = _Recording(dwa.planner, out)
        run_direct(dwa, case.scenario, config, case.case_id)
        run_direct(_RecordingNav(config, out), case.scenario, config, case.case_id)
    return out


def _planners(config: Config) -> tuple[DWAPlanner, NumpyDwaPlanner, MatrixDwaPlanner]:
    a = config.arena
    args = (config.dwa, a.robot_radius, a.range_max, a.laser_offset_x)
    return DWAPlanner(*args), NumpyDwaPlanner(*args), MatrixDwaPlanner(*args)


def test_distances_match_the_matrix_product_on_random_points():
    rng = np.random.default_rng(7)
    for count in (1, 2, 17, 360):
        x, y = rng.uniform(-0.3, 0.3, (2, 41, 15))
        points = rng.uniform(-1.0, 1.0, (count, 2))
        np.testing.assert_allclose(nearest_distances(x, y, points), matrix_distances(x, y, points), rtol=0, atol=1e-9)
    # A pose on a point: distance 0 exactly (the matrix product clamps its rounding below 0).
    assert nearest_distances(np.array([[0.25]]), np.array([[-0.5]]), np.array([[0.25, -0.5]]))[0, 0] == 0.0
    assert np.isinf(nearest_distances(np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((0, 2)))).all()


def _decision(d) -> tuple:
    return d.v, d.w, d.status, d.admissible, d.score if math.isfinite(d.score) else None


def test_clearances_and_decisions_match_the_references_on_recorded_situations():
    config = Config()
    situations = record_situations(config, scenarios=2, seconds=10.0)  # (bench/dwa_speed.py records more)
    assert len(situations) > 100
    new, numpy_ref, matrix_ref = _planners(config)
    statuses = set()
    for ranges, angles, goal, velocity in situations:
        points = numpy_ref._nearby_points(ranges, angles)
        np.testing.assert_array_equal(points, matrix_ref._nearby_points(ranges, angles))
        v, w = numpy_ref.window(velocity)
        arcs = numpy_ref.rollout(v, w)
        for mine, theirs in zip(arcs, matrix_ref.rollout(v, w), strict=True):
            np.testing.assert_array_equal(mine, theirs)
        mine, now = numpy_ref._clearances(arcs[0], arcs[1], points)
        theirs, ref_now = matrix_ref._clearances(arcs[0], arcs[1], points)
        np.testing.assert_allclose(mine, theirs, rtol=0, atol=1e-9)
        assert now == ref_now
        d, e = numpy_ref.decide(ranges, angles, goal, velocity), matrix_ref.decide(ranges, angles, goal, velocity)
        assert (d.v, d.w, d.status, d.admissible) == (e.v, e.w, e.status, e.admissible)
        # The compiled planner: the numpy planner's points, window and decision bit for bit, its score included.
        np.testing.assert_array_equal(scan_to_points(ranges, angles, new.range_max, new.laser_x),
                                      numpy_scan_to_points(ranges, angles, new.range_max, new.laser_x))
        np.testing.assert_array_equal(by_rows(new._nearby_points(ranges, angles)), points)
        for mine, theirs in zip(new.grid(velocity), (v, w), strict=True):
            np.testing.assert_array_equal(mine, np.unique(theirs))
        assert _decision(new.decide(ranges, angles, goal, velocity)) == _decision(d)
        statuses.add(d.status)
    assert "ok" in statuses  # the situations include real choices, not only goals and recoveries


def test_compiled_evaluation_matches_the_numpy_planner_on_random_scans():
    # Random clutter, goals and velocities (inside and outside the limits): empty scans, walls at the
    # robot, every beam a hit.
    config = Config()
    new, numpy_ref, _ = _planners(config)
    rng = np.random.default_rng(3)
    angles = np.linspace(0.0, 2.0 * math.pi, 360, endpoint=False)
    statuses = set()
    for case in range(300):
        ranges = rng.uniform(0.05 + 0.3 * (case % 3), 3.5, 360)
        ranges[rng.random(360) < (case % 5) / 4.0] = 3.5  # no hit
        goal = tuple(rng.uniform(-3.0, 3.0, 2)) if case % 50 != 5 else (0.01, -0.02)
        velocity = (float(rng.uniform(-0.2, 0.2)), float(rng.uniform(-1.8, 1.8)))
        if case % 10 == 0:  # standing, boxed in, facing the goal: stuck, the recovery turns
            ranges, goal, velocity = np.full(360, 0.16 + case / 3000.0), (2.0, 0.0), (0.0, 0.0)
        if case % 7 == 0:  # a read-only float32 scan (as from a message buffer): the same, no new signature
            ranges = np.frombuffer(ranges.astype(np.float32).tobytes(), dtype=np.float32)
        for mine, theirs in zip(new.grid(velocity), numpy_ref.window(velocity), strict=True):
            np.testing.assert_array_equal(mine, np.unique(theirs))
        np.testing.assert_array_equal(by_rows(new._nearby_points(ranges, angles)),
                                      numpy_ref._nearby_points(ranges, angles))
        d, e = new.decide(ranges, angles, goal, velocity), numpy_ref.decide(ranges, angles, goal, velocity)
        assert _decision(d) == _decision(e), case
        statuses.add(d.status)
    assert statuses == {"ok", "recovery", "goal"}
    assert len(_scan_points.signatures) == len(_cell_points.signatures) == 1
