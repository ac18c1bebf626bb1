"""The camera model behind the semantic inputs: field of view, range, noise; rewards stay on the truth."""

import math

import numpy as np
import pytest

from common.arena.detection import detect
from common.arena.scenario import MoverSpec, Scenario
from common.arena.vector import VectorArena
from common.config import Config
from common.geometry import nearest_clearance, to_robot_frame

STOP = 2
CLEARANCE_AT_0_9 = 0.9 - 0.2 - 0.11  # a human (r 0.2) 0.9 m from the robot's centre (r 0.11)


def _arena(**arena_fields) -> VectorArena:
    config = Config()
    config.arena.stage = "semantic"
    config.arena.detection_noise = 0.0
    for name, value in arena_fields.items():
        setattr(config.arena, name, value)
    env = VectorArena(config, 1, seed=0)
    env.reset()
    return env


def _human_at(env, position, heading=0.0):
    human = MoverSpec(kind="human", radius=0.2, position=list(position), heading=0.0, speed=0.0, seed=1)
    scenario = Scenario(size=4.0, obstacles=[], movers=[human], robot_pose=(0.0, 0.0, heading), goal=(1.5, 1.5))
    return env.load_scenario(0, scenario)


def test_the_default_camera_sees_all_around():
    assert Config().arena.detection_fov_deg == 360.0
    obs = _human_at(_arena(), (-0.9, 0.0))  # behind
    assert obs[362] == pytest.approx(CLEARANCE_AT_0_9, abs=1e-6) and abs(obs[363]) == pytest.approx(math.pi)


def test_a_human_ahead_is_seen_and_one_beside_is_not_with_a_90_deg_camera():
    env = _arena(detection_fov_deg=90.0)
    obs = _human_at(env, (0.9, 0.0))
    assert obs[362] == pytest.approx(CLEARANCE_AT_0_9, abs=1e-6) and obs[363] == pytest.approx(0.0, abs=1e-6)
    obs = _human_at(env, (0.6, 0.6))  # 45 deg to the left: the edge of the view
    assert obs[363] == pytest.approx(math.pi / 4, abs=1e-6)
    obs = _human_at(env, (0.0, 0.9))  # on the left, outside the view
    assert (obs[362], obs[363]) == (10.0, 0.0)


def test_out_of_view_humans_still_cost_their_violation_and_show_their_true_clearance():
    env = _arena(detection_fov_deg=90.0)
    env.config.rewards.violation_penalty = "step"  # charged on the first step, though it starts inside
    _human_at(env, (0.0, 0.9))
    obs, rewards, _, _, infos = env.step(np.array([STOP]))
    assert obs[0, 362] == 10.0
    assert infos["events"]["human_violation"][0]
    assert infos["human_clearance"][0] == pytest.approx(CLEARANCE_AT_0_9, abs=1e-6)
    assert rewards[0] == pytest.approx(-0.2 - 10.0)


def test_the_view_turns_with_the_robot():
    env = _arena(detection_fov_deg=90.0)
    obs = _human_at(env, (0.0, 0.9), heading=math.pi / 2)
    assert obs[362] == pytest.approx(CLEARANCE_AT_0_9, abs=1e-6) and obs[363] == pytest.approx(0.0, abs=1e-6)
    assert _human_at(env, (0.0, 0.9), heading=-math.pi / 2)[362] == 10.0


def test_beyond_the_detection_range_nothing_is_seen():
    env = _arena(detection_range=0.8)
    assert _human_at(env, (0.9, 0.0))[362] == 10.0
    assert _human_at(env, (0.7, 0.0))[362] == pytest.approx(0.7 - 0.31, abs=1e-6)


def test_detection_noise_has_the_configured_spread_around_the_truth():
    env = _arena(detection_noise=0.05)
    _human_at(env, (1.5, 0.0))
    clearances = [env.step(np.array([STOP]))[0][0, 362] for _ in range(400)]
    clearances = np.array(clearances)
    assert np.all(clearances < 10.0)  # a stationary human straight ahead is seen every step
    assert abs(clearances.mean() - (1.5 - 0.31)) < 0.01
    assert 0.04 < clearances.std() < 0.06  # radial noise = one axis's 0.05 m


def test_detect_and_nearest_clearance_on_batches():
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, math.pi]])
    points = np.array([[[1.0, 0.0], [0.0, 2.0], [3.0, 3.0]], [[0.0, 1.0], [2.0, 1.0], [0.6, 1.2]]])
    relative = to_robot_frame(poses, points)
    np.testing.assert_allclose(relative[1, 0], [1.0, 0.0], atol=1e-12)  # ahead of a robot facing -x
    candidates = np.array([[True, True, False], [True, True, True]])
    seen, reported = detect(relative, candidates, 90.0, 3.5, None)
    assert seen.tolist() == [[True, False, False], [True, False, True]]
    clearance, angle = nearest_clearance(reported, seen, 0.2, 0.11)
    np.testing.assert_allclose(clearance, [1.0 - 0.31, math.hypot(0.4, 0.2) - 0.31])
    np.testing.assert_allclose(angle, [0.0, math.atan2(-0.2, 0.4)], atol=1e-12)
    clearance, angle = nearest_clearance(reported, np.zeros_like(seen), 0.2, 0.11)
    assert clearance.tolist() == [10.0, 10.0] and angle.tolist() == [0.0, 0.0]


def test_bad_camera_settings_are_refused():
    for fields in ({"detection_fov_deg": 0.0}, {"detection_fov_deg": 400.0}, {"detection_noise": -1.0}):
        with pytest.raises(ValueError, match="detection"):
            _arena(**fields)
