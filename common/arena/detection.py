"""The onboard camera's pose estimation: which humans and robots the robot sees, and how well.

One model for training and deployment. The hardware-less bridge's `detections/{humans,robots}` come
from `detect`, and the simulator's semantic inputs from its compiled twin in `VectorArena`'s
`_observe_kernel` (one call per step for the batch), which a test pins to `detect` bit for bit; so an
agent trains on the detections it will later be driven with (ARENA2D, too, gave its agent only the
humans inside a 90 deg field of view).

A mover is seen when its centre lies within `arena.detection_range` of the robot's centre and
within half of `arena.detection_fov_deg` of the heading (360 = all around). Its reported position is
the true centre in the robot frame plus Gaussian noise of `arena.detection_noise` [m] per axis. With
per-episode variety (`common/arena/variety.py`) these differ per episode, and a seen mover can be missed on a
frame (a lost marker) with the episode's dropout probability.
Rewards and metrics never use detections: they use the true clearances.

What the network gets of a frame's detections of one class (the observation table,
`common/arena/observation.py`) is made by two compiled functions that the simulator's kernel and the
deployed packer (`deploy/control/packer.py`) both call, so training and deployment agree bit for bit:

- `track_velocities`: each detection's velocity, from the previous frame's detections of its class (the
  camera reports positions only, unlabelled). The rule: both frames go into the world (odom) frame with
  the robot's pose at each, so the robot's own motion drops out; detections pair one to one, nearest pair
  first, only within `gate_speed * dt` of each other (a pair farther apart is two different movers); a
  paired detection's velocity is its displacement over `dt`, smoothed with the previous detection's
  velocity when that one was paired too (`v = s * v_prev + (1 - s) * v_raw`), then turned into the
  current robot frame; an unpaired one (just seen, or the first frame: `dt` <= 0 or no previous
  detections) has velocity 0 and is not `tracked`. Then this frame becomes the previous one.
- `nearest_detections`: the K nearest detections by clearance (centre distance minus both radii),
  nearest first, ties to the earlier detection, as a table of `observation.DETECTION_COLUMNS` rows
  (clearance, angle, vx, vy, tracked), missing rows `observation.NO_DETECTION_ROW`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from common.geometry import NO_DETECTION_ANGLE, NO_DETECTION_DISTANCE


def in_view(relative: np.ndarray, fov_deg: float | np.ndarray, range_m: float | np.ndarray) -> np.ndarray:
    """(N, C) bool: which robot-frame centres (N, C, 2) the camera sees; `fov_deg` [deg] and `range_m` [m]
    one for all rows, or (N,) one per row (the per-episode variety of `VectorArena`'s envs)."""
    x, y = relative[..., 0], relative[..., 1]
    fov = np.asarray(fov_deg, dtype=np.float64)
    reach = np.asarray(range_m, dtype=np.float64)
    if fov.ndim:
        fov = fov[:, None]
    if reach.ndim:
        reach = reach[:, None]
    seen = np.hypot(x, y) <= reach
    narrow = fov < 360.0
    if np.any(narrow):
        seen &= ~narrow | (np.abs(np.arctan2(y, x)) <= np.radians(fov) / 2)
    return seen


def detect(relative: np.ndarray, candidates: np.ndarray, fov_deg: float | np.ndarray, range_m: float | np.ndarray,
           noise: np.ndarray | None, missed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The camera's detections: (seen (N, C) bool, reported positions (N, C, 2)).

    `relative`: true centres in the robot frame (`common.geometry.to_robot_frame`); `candidates`:
    which slots hold a human or robot; `noise`: (N, C, 2) Gaussian draws already scaled by
    `arena.detection_noise`, or None; `missed`: (N, C) bool, the movers the camera loses on this frame
    (`arena.variety_detection_dropout`), or None; `fov_deg`, `range_m`: as `in_view` takes them.
    Visibility is decided on the true centre, the report carries the noise. The nearest report is
    `common.geometry.nearest_clearance(reported, seen, radii, r)`, as the deployed agent computes it from a
    PoseArray.
    """
    seen = candidates & in_view(relative, fov_deg, range_m)
    if missed is not None:
        seen &= ~missed
    return seen, relative if noise is None else relative + noise


@njit(cache=True)
def track_velocities(previous, previous_velocity, previous_tracked, previous_count, reported, pose, dt, gate_speed,
                     smoothing):
    """Velocities of one frame's detections of one class (the rule: the module docstring).

    `previous` (P, 2), `previous_velocity` (P, 2), `previous_tracked` (P,): the previous frame's detections,
    world (odom) frame, of which the first `previous_count` count; `reported` (M, 2): this frame's, in the
    robot frame of `pose` (x, y, theta) (the world frame); `dt` [s] since the previous frame.
    Returns (world (M, 2), world velocity (M, 2), tracked (M,) bool, robot-frame velocity (M, 2)): the
    first three are the next call's previous frame.
    """
    m = reported.shape[0]
    c, s = math.cos(pose[2]), math.sin(pose[2])
    world = np.empty((m, 2))
    world_velocity = np.zeros((m, 2))
    tracked = np.zeros(m, dtype=np.bool_)
    for j in range(m):  # geometry.to_world_frame's arithmetic
        world[j, 0] = pose[0] + c * reported[j, 0] - s * reported[j, 1]
        world[j, 1] = pose[1] + s * reported[j, 0] + c * reported[j, 1]
    taken = np.zeros(previous_count, dtype=np.bool_)
    gate = gate_speed * dt
    for _ in range(min(m, previous_count) if dt > 0.0 else 0):
        best, bi, bj = gate, -1, -1
        for j in range(m):
            if tracked[j]:
                continue
            for i in range(previous_count):
                if taken[i]:
                    continue
                d = math.hypot(world[j, 0] - previous[i, 0], world[j, 1] - previous[i, 1])
                if d <= gate and (bj < 0 or d < best):
                    best, bi, bj = d, i, j
        if bj < 0:
            break
        tracked[bj] = taken[bi] = True
        for a in range(2):
            raw = (world[bj, a] - previous[bi, a]) / dt
            if previous_tracked[bi]:
                raw = smoothing * previous_velocity[bi, a] + (1.0 - smoothing) * raw
            world_velocity[bj, a] = raw
    velocity = np.empty((m, 2))
    for j in range(m):  # geometry.to_robot_frame's rotation
        velocity[j, 0] = c * world_velocity[j, 0] + s * world_velocity[j, 1]
        velocity[j, 1] = -s * world_velocity[j, 0] + c * world_velocity[j, 1]
    return world, world_velocity, tracked, velocity


@njit(cache=True)
def nearest_detections(reported, radii, robot_radius, velocity, tracked, k):
    """(k, 5) float64: the `k` nearest of the detections `reported` (M, 2) (robot frame, radii (M,)) as
    DETECTION_COLUMNS rows (clearance, angle, vx, vy, tracked), nearest first, ties to the earlier
    detection; `velocity` (M, 2) and `tracked` (M,) from `track_velocities` (zeros without velocities).
    Rows beyond M read NO_DETECTION_ROW."""
    m = reported.shape[0]
    out = np.zeros((k, 5))
    gaps = np.empty(m)
    for j in range(m):
        gaps[j] = math.hypot(reported[j, 0], reported[j, 1]) - radii[j] - robot_radius
    taken = np.zeros(m, dtype=np.bool_)
    for row in range(k):
        best, bj = np.inf, -1
        for j in range(m):
            if not taken[j] and gaps[j] < best:
                best, bj = gaps[j], j
        if bj < 0:
            out[row, 0] = NO_DETECTION_DISTANCE
            out[row, 1] = NO_DETECTION_ANGLE
            continue
        taken[bj] = True
        out[row, 0] = gaps[bj]
        out[row, 1] = math.atan2(reported[bj, 1], reported[bj, 0])
        out[row, 2] = velocity[bj, 0]
        out[row, 3] = velocity[bj, 1]
        out[row, 4] = 1.0 if tracked[bj] else 0.0
    return out
