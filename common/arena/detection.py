"""The onboard camera's pose estimation: which humans and robots the robot sees, and how well.

One model for training and deployment. The simulator's semantic inputs (`VectorArena`) and the
hardware-less bridge's `detections/{humans,robots}` both come from `detect`, so an agent trains on
the detections it will later be driven with (ARENA2D, too, gave its agent only the humans inside a
90 deg field of view).

A mover is seen when its centre lies within `arena.detection_range` of the robot's centre and
within half of `arena.detection_fov_deg` of the heading (360 = all around). Its reported position is
the true centre in the robot frame plus Gaussian noise of `arena.detection_noise` [m] per axis.
Rewards and metrics never use detections: they use the true clearances.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from common.arena.observation import NO_DETECTION_ANGLE, NO_DETECTION_DISTANCE


def to_robot_frame(poses: np.ndarray, points: np.ndarray) -> np.ndarray:
    """World points (N, C, 2) seen from robot poses (N, 3) (x, y, theta): (N, C, 2), x ahead, y left."""
    dx = points[..., 0] - poses[:, 0:1]
    dy = points[..., 1] - poses[:, 1:2]
    c = np.cos(poses[:, 2:3])
    s = np.sin(poses[:, 2:3])
    return np.stack((c * dx + s * dy, -s * dx + c * dy), axis=-1)


def in_view(relative: np.ndarray, fov_deg: float, range_m: float) -> np.ndarray:
    """(N, C) bool: which robot-frame centres (N, C, 2) the camera sees."""
    x, y = relative[..., 0], relative[..., 1]
    seen = np.hypot(x, y) <= range_m
    if fov_deg < 360.0:
        seen &= np.abs(np.arctan2(y, x)) <= np.radians(fov_deg) / 2
    return seen


def detect(relative: np.ndarray, candidates: np.ndarray, fov_deg: float, range_m: float,
           noise: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """The camera's detections: (seen (N, C) bool, reported positions (N, C, 2)).

    `relative`: true centres in the robot frame; `candidates`: which slots hold a human or robot;
    `noise`: (N, C, 2) Gaussian draws already scaled by `arena.detection_noise`, or None.
    Visibility is decided on the true centre, the report carries the noise.
    """
    seen = candidates & in_view(relative, fov_deg, range_m)
    return seen, relative if noise is None else relative + noise


def nearest_detection(reported: np.ndarray, seen: np.ndarray, radii: np.ndarray | float,
                      robot_radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(clearance, angle) per env of the nearest seen detection, as the deployed agent computes it
    from a PoseArray: reported centre distance minus both radii, and the bearing. Nothing seen:
    NO_DETECTION_DISTANCE, NO_DETECTION_ANGLE."""
    reported = np.ascontiguousarray(reported, dtype=np.float64)
    radii = np.ascontiguousarray(np.broadcast_to(np.asarray(radii, dtype=np.float64), seen.shape))
    return _nearest(reported, np.ascontiguousarray(seen), radii, float(robot_radius))


@njit(cache=True)
def _nearest(reported, seen, radii, robot_radius):
    # compiled: on the actors' hot path this replaced ~15 us of numpy per call by well under 1 us
    n, c = seen.shape
    clearance = np.full(n, NO_DETECTION_DISTANCE)
    angle = np.full(n, NO_DETECTION_ANGLE)
    for i in range(n):
        best = np.inf
        for k in range(c):
            if seen[i, k]:
                d = math.hypot(reported[i, k, 0], reported[i, k, 1])
                if d < best:
                    best = d
                    clearance[i] = d - radii[i, k] - robot_radius
                    angle[i] = math.atan2(reported[i, k, 1], reported[i, k, 0])
    return clearance, angle
