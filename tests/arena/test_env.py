"""ArenaEnv: the Gymnasium check, determinism, info contents, bad input."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import common.arena  # noqa: F401  (registers the ids)
from common.arena.env import ArenaEnv
from common.config import Config

IDS = ["arenaz/Arena-Static-v0", "arenaz/Arena-Dynamic-v0", "arenaz/Arena-Semantic-v0"]


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # not even a warning
        check_env(env.unwrapped)
    env.close()


def test_the_motion_inputs_pass_the_check_and_stay_within_their_bounds():
    """Issue 19's inputs (more movers, velocities, past scans) on the crowd stage's fast walkers."""
    config = Config()
    config.arena.stage = "crowd"
    config.arena.observed_humans, config.arena.observed_robots = 3, 2
    config.arena.observed_velocities, config.arena.scan_history = True, 2
    made = gym.make("arenaz/Arena-Crowd-v0", config=config)
    env = made.unwrapped
    assert env.observation_space.shape == (env.layout.size,) and env.layout.name.endswith("+velocities+history2")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # not even a warning
        check_env(env)
    obs, _ = env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(200):
        obs, _, terminated, truncated, _ = env.step(int(rng.integers(7)))
        assert env.observation_space.contains(obs)
        if terminated or truncated:
            env.reset()
    made.close()


def _rollout(env: ArenaEnv, seed: int, steps: int):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(99)
    frames = [obs]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(int(rng.integers(7)))
        frames.append(obs)
        frames.append(np.array([reward, terminated, truncated]))
        if terminated or truncated:
            frames.append(env.reset()[0])
    return np.concatenate(frames)


def test_same_seed_same_episode_bit_for_bit_and_other_seed_differs():
    config = Config()
    config.arena.noise = "medium"
    a = _rollout(ArenaEnv(config, stage="semantic"), 7, 150)
    b = _rollout(ArenaEnv(config, stage="semantic"), 7, 150)
    c = _rollout(ArenaEnv(config, stage="semantic"), 8, 150)
    assert a.tobytes() == b.tobytes()
    assert a.shape != c.shape or a.tobytes() != c.tobytes()


def test_observation_layout_and_info():
    config = Config()
    config.arena.detection_fov_deg, config.arena.detection_noise = 360.0, 0.0  # a perfect camera all around
    env = ArenaEnv(config, stage="semantic")
    obs, info = env.reset(seed=0)
    assert obs.shape == (366,) and obs.dtype == np.float32
    assert obs in env.observation_space
    assert np.all(obs[:360] >= 0.12) and np.all(obs[:360] <= 3.5)
    assert -np.pi < obs[361] <= np.pi
    assert set(info) >= {"human_clearance", "robot_clearance"}
    _, _, _, _, info = env.step(0)
    assert set(info["events"]) == {"goal", "collision", "timeout", "human_violation", "robot_violation"}
    assert all(isinstance(v, bool) for v in info["events"].values())
    assert isinstance(info["human_clearance"], float)
    assert obs[362] == pytest.approx(info["human_clearance"], abs=0.05)  # moved by one step at most
    static = ArenaEnv(stage="static")
    obs, info = static.reset(seed=0)
    assert obs.shape == (362,)
    assert info["human_clearance"] == 10.0


def test_noise_levels_change_ranges_deterministically():
    clean = ArenaEnv(stage="static").reset(seed=3)[0]
    config = Config()
    config.arena.noise = "high"
    noisy = ArenaEnv(config, stage="static").reset(seed=3)[0]
    assert not np.array_equal(clean[:360], noisy[:360])
    assert np.array_equal(clean[360:], noisy[360:])


def test_bad_input_names_the_allowed_values():
    env = ArenaEnv(stage="static")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="allowed 0..6"):
        env.step(7)
    with pytest.raises(ValueError, match="allowed: static, dynamic, semantic, crowd"):
        ArenaEnv(stage="maze")
    config = Config()
    config.arena.noise = "loud"
    with pytest.raises(ValueError, match="allowed: none, low, medium, high"):
        ArenaEnv(config)
    with pytest.raises(ValueError, match="finite"):
        env.world.advance(0.1, float("nan"), 0.1)
    with pytest.raises(RuntimeError, match="reset"):
        ArenaEnv(stage="static").step(0)
