"""common/geometry.py against straightforward per-element references."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.geometry import (
    NO_DETECTION_ANGLE,
    NO_DETECTION_DISTANCE,
    nearest_clearance,
    point_to_robot_frame,
    point_to_world_frame,
    range_and_bearing,
    to_robot_frame,
    to_world_frame,
    wrap_angle,
)


def _reference_wrap(angle: float) -> float:
    """(-pi, pi] by repeated shifting, the textbook way."""
    while angle > math.pi:
        angle -= 2 * math.pi
    while angle <= -math.pi:
        angle += 2 * math.pi
    return angle


@pytest.mark.parametrize("angle, expected", [
    (math.pi, math.pi), (-math.pi, math.pi), (3 * math.pi, math.pi), (-3 * math.pi, math.pi),
    (0.0, 0.0), (2 * math.pi, 0.0), (-2 * math.pi, 0.0), (math.pi / 2, math.pi / 2), (-math.pi / 2, -math.pi / 2),
    (math.pi + 1e-9, -math.pi + 1e-9), (-math.pi + 1e-9, -math.pi + 1e-9),
])
def test_wrap_angle_edges_at_plus_minus_pi(angle, expected):
    assert wrap_angle(angle) == pytest.approx(expected, abs=1e-12)
    assert -math.pi < wrap_angle(angle) <= math.pi


def test_wrap_angle_matches_the_reference_and_floats_match_arrays_bit_for_bit():
    angles = np.concatenate([np.random.default_rng(0).uniform(-20, 20, 5000),
                             [math.pi, -math.pi, 0.0, -0.0, 2 * math.pi, np.nextafter(math.pi, 4.0)]])
    wrapped = wrap_angle(angles)
    assert isinstance(wrapped, np.ndarray) and np.all(wrapped >= -math.pi) and np.all(wrapped <= math.pi)
    difference = np.abs(wrapped - [_reference_wrap(float(a)) for a in angles])
    assert np.all(np.minimum(difference, np.abs(difference - 2 * math.pi)) < 1e-12)  # equal, or -pi for +pi
    assert wrap_angle(np.nextafter(math.pi, 4.0)) == -math.pi  # one ulp above pi rounds to the far end
    as_floats = np.array([wrap_angle(float(a)) for a in angles])
    assert as_floats.tobytes() == wrapped.tobytes()
    assert isinstance(wrap_angle(np.float32(1.0)), float) and isinstance(wrap_angle(7), float)


def _random_poses_and_points(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.uniform(-3, 3, (5, 3)), rng.uniform(-3, 3, (5, 4, 2))


def test_to_robot_frame_against_rotation_matrices_and_to_world_frame_inverts_it():
    poses, points = _random_poses_and_points(1)
    relative = to_robot_frame(poses, points)
    for i, (x, y, theta) in enumerate(poses):
        rotation = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
        np.testing.assert_allclose(relative[i], (points[i] - [x, y]) @ rotation, atol=1e-12)
    np.testing.assert_allclose(to_world_frame(poses, relative), points, atol=1e-12)
    facing_left = np.array([[1.0, 1.0, math.pi / 2]])
    np.testing.assert_allclose(to_robot_frame(facing_left, np.array([[[1.0, 2.0]]])), [[[1.0, 0.0]]], atol=1e-12)
    np.testing.assert_allclose(to_world_frame(facing_left, np.array([[[0.0, 1.0]]])), [[[0.0, 1.0]]], atol=1e-12)


def test_range_and_bearing_against_per_element_maths():
    poses, points = _random_poses_and_points(2)
    targets = points[:, 0]
    distance, angle = range_and_bearing(poses, targets)
    for i, ((x, y, theta), (tx, ty)) in enumerate(zip(poses, targets, strict=True)):
        assert distance[i] == pytest.approx(math.hypot(tx - x, ty - y))
        assert angle[i] == pytest.approx(_reference_wrap(math.atan2(ty - y, tx - x) - theta), abs=1e-12)
    behind = range_and_bearing(np.array([[0.0, 0.0, math.pi / 2]]), np.array([[0.0, -1.0]]))
    assert behind[1][0] == math.pi  # wrapped to +pi, not -pi


def test_nearest_clearance_picks_the_smallest_clearance_of_the_masked_movers():
    rng = np.random.default_rng(3)
    offsets = rng.uniform(-3, 3, (50, 6, 2))
    mask = rng.random((50, 6)) < 0.5
    radii = rng.uniform(0.1, 0.4, (50, 6))
    clearance, bearing = nearest_clearance(offsets, mask, radii, 0.11)
    for i in range(50):
        gaps = [(math.hypot(*offsets[i, k]) - radii[i, k] - 0.11, k) for k in range(6) if mask[i, k]]
        if not gaps:
            assert (clearance[i], bearing[i]) == (NO_DETECTION_DISTANCE, NO_DETECTION_ANGLE)
            continue
        gap, k = min(gaps)
        assert clearance[i] == pytest.approx(gap)
        assert bearing[i] == pytest.approx(math.atan2(offsets[i, k, 1], offsets[i, k, 0]))


def test_nearest_clearance_takes_one_radius_for_all_and_matches_numpy_bit_for_bit():
    rng = np.random.default_rng(4)
    offsets = rng.uniform(-3, 3, (20, 5, 2))
    mask = np.ones((20, 5), dtype=bool)
    clearance, _ = nearest_clearance(offsets, mask, 0.2, 0.11)
    numpy_min = (np.hypot(offsets[..., 0], offsets[..., 1]) - 0.2 - 0.11).min(axis=1)
    assert clearance.tobytes() == numpy_min.tobytes()  # the rewards' thresholds see the same numbers
    empty = nearest_clearance(np.zeros((2, 0, 2)), np.zeros((2, 0), dtype=bool), 0.2, 0.11)
    assert empty[0].tolist() == [NO_DETECTION_DISTANCE] * 2 and empty[1].tolist() == [NO_DETECTION_ANGLE] * 2


def test_the_one_point_transforms_are_the_batched_ones():
    pose, point = (0.4, -1.2, 2.3), (1.5, 0.7)
    seen = point_to_robot_frame(pose, point)
    assert seen == tuple(to_robot_frame(np.array([pose]), np.array([[point]]))[0, 0])
    assert all(isinstance(v, float) for v in seen)
    assert point_to_world_frame(pose, seen) == pytest.approx(point, abs=1e-12)
