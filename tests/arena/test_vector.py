"""VectorArena: equal to N single envs, auto-reset, reset rules, bad input."""

import numpy as np
import pytest

from common.arena.detection import detect, nearest_detections, track_velocities
from common.arena.env import ArenaEnv
from common.arena.laser import cast_scan, laser_poses
from common.arena.vector import VectorArena, _observe_kernel
from common.config import Config
from common.geometry import NO_DETECTION_DISTANCE, nearest_clearance, range_and_bearing, to_robot_frame


def _config(stage="semantic", noise="low", timeout_s=4.0) -> Config:
    config = Config()
    config.arena.stage = stage
    config.arena.noise = noise
    config.arena.timeout_s = timeout_s  # short episodes, so the test crosses many auto-resets
    return config


@pytest.mark.parametrize("stage", ["static", "semantic", "crowd"])
def test_vectorized_equals_n_singles_bit_for_bit(stage):
    config = _config(stage, timeout_s=6.0)
    n, seed = 3, 20
    vector = VectorArena(config, n, seed=seed)
    obs, _ = vector.reset()
    singles = [ArenaEnv(config) for _ in range(n)]
    for i, env in enumerate(singles):
        first, _ = env.reset(seed=seed + i)
        assert first.tobytes() == obs[i].tobytes()
    rng = np.random.default_rng(0)
    ends = {"goal": 0, "collision": 0, "timeout": 0}
    for _ in range(300):
        actions = rng.choice(7, size=n, p=[0.7, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05])  # mostly ahead: crashes
        obs, rewards, terminated, truncated, infos = vector.step(actions)
        for i, env in enumerate(singles):
            o, r, term, trunc, info = env.step(int(actions[i]))
            assert o.tobytes() == infos["final_obs"][i].tobytes()
            assert (r, term, trunc) == (rewards[i], terminated[i], truncated[i])
            assert info["events"] == {k: bool(v[i]) for k, v in infos["events"].items()}
            assert info["human_clearance"] == infos["human_clearance"][i]
            if term or trunc:
                for name in ends:
                    ends[name] += info["events"][name]
                assert env.reset()[0].tobytes() == obs[i].tobytes()
            else:
                assert o.tobytes() == obs[i].tobytes()
    assert ends["collision"] > 0 and ends["timeout"] > 0


def test_auto_reset_info_and_shapes():
    vector = VectorArena(_config("dynamic", "none", timeout_s=0.5), 4, seed=1)
    obs, _ = vector.reset()
    assert obs.shape == (4, 362) and obs.dtype == np.float32
    for _ in range(5):
        obs, rewards, terminated, truncated, infos = vector.step(np.full(4, 2))  # stop: nobody crashes
        assert rewards.shape == (4,) and rewards.dtype == np.float32
        assert terminated.dtype == bool and truncated.dtype == bool
        assert infos["final_obs"].shape == (4, 362)
    assert truncated.all() and not terminated.any()
    assert infos["episode_length"].tolist() == [5, 5, 5, 5]
    assert not np.array_equal(infos["final_obs"], obs)  # next episodes' first observations
    for world in vector.worlds:
        assert world.robot_pose[:2] == (0.0, 0.0)
    obs, *_ , infos = vector.step(np.full(4, 2))
    assert infos["episode_length"].tolist() == [1, 1, 1, 1]


def test_env_i_is_seeded_with_seed_plus_i():
    a = VectorArena(_config(), 3, seed=5)
    b = VectorArena(_config(), 2, seed=6)
    obs_a, _ = a.reset()
    obs_b, _ = b.reset()
    assert obs_a[1].tobytes() == obs_b[0].tobytes()
    assert obs_a[2].tobytes() == obs_b[1].tobytes()
    again, _ = a.reset(seed=5)
    assert again.tobytes() == VectorArena(_config(), 3, seed=5).reset()[0].tobytes()


def test_bad_input():
    vector = VectorArena(_config(), 2, seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        vector.step(np.array([0, 0]))
    vector.reset()
    with pytest.raises(ValueError, match="allowed 0..6"):
        vector.step(np.array([0, 9]))
    with pytest.raises(ValueError, match="expected 2 actions"):
        vector.step(np.array([0, 1, 2]))
    with pytest.raises(ValueError, match="integers"):
        vector.step(np.array([0.5, 1.0]))
    with pytest.raises(ValueError, match="allowed: static, dynamic, semantic, crowd"):
        VectorArena(_config(stage="corridor"), 2)


def test_infos_carry_the_episode_totals_an_episode_result_needs():
    config = _config("semantic", "none", timeout_s=3.0)
    n = 4
    vector = VectorArena(config, n, seed=3)
    vector.reset()
    running = {name: np.zeros(n, dtype=np.int64) for name in ("collision", "human_violation", "robot_violation")}
    returns, lengths = np.zeros(n), np.zeros(n, dtype=np.int64)
    rng = np.random.default_rng(1)
    ended = 0
    for _ in range(200):
        _, rewards, terminated, truncated, infos = vector.step(rng.integers(0, 7, size=n))
        returns += rewards
        lengths += 1
        for name in running:
            running[name] += infos["events"][name]
        assert infos["episode_return"].tolist() == returns.tolist()
        assert infos["episode_length"].tolist() == lengths.tolist()
        assert infos["episode_collisions"].tolist() == running["collision"].tolist()
        assert infos["episode_human_violations"].tolist() == running["human_violation"].tolist()
        assert infos["episode_robot_violations"].tolist() == running["robot_violation"].tolist()
        assert (infos["episode_avoidable_human_violations"] <= infos["episode_human_violations"]).all()
        done = terminated | truncated
        ended += int(done.sum())
        returns[done] = lengths[done] = 0
        for count in running.values():
            count[done] = 0
    assert ended > n


def test_gymnasium_vector_wrappers_work_on_it():
    import gymnasium as gym
    from gymnasium.wrappers.vector import RecordEpisodeStatistics

    vector = VectorArena(_config("static", "none", timeout_s=2.0), 3, seed=5)
    assert isinstance(vector, gym.vector.VectorEnv)
    assert vector.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    assert vector.single_observation_space.shape == (362,) and vector.action_space.shape == (3,)
    env = RecordEpisodeStatistics(vector)
    obs, _ = env.reset(seed=5)
    assert env.observation_space.contains(obs)
    recorded = 0
    for _ in range(60):
        obs, _, terminated, truncated, infos = env.step(env.action_space.sample())
        done = terminated | truncated
        if done.any():
            assert infos["_episode"].tolist() == done.tolist() == infos["_final_obs"].tolist()
            np.testing.assert_allclose(infos["episode"]["r"][done], infos["episode_return"][done], rtol=1e-12)
            assert infos["episode"]["l"][done].tolist() == infos["episode_length"][done].tolist()
            recorded += int(done.sum())
    assert recorded >= 3 and env.episode_count == recorded
    with pytest.raises(ValueError, match="no options"):
        vector.reset(options={"reset_mask": np.ones(3, dtype=bool)})


def test_the_laser_casts_from_the_burgers_base_scan():
    config = _config("static", "none")
    vector = VectorArena(config, 2, seed=7)
    obs, _ = vector.reset()
    for _ in range(3):
        obs, *_ = vector.step(np.array([0, 3]))
    for i, world in enumerate(vector.worlds):
        segments, circles = world.geometry()
        laser = laser_poses(np.array([world.robot_pose]), config.arena.laser_offset_x)[0]
        np.testing.assert_array_equal(obs[i, :360], cast_scan(laser, segments, circles))
        assert laser[0] != world.robot_pose[0]


def test_lds01_zeros_leave_the_observations_as_they_were():
    # the simulated LDS-01 reports no return as 0.0; observations read it as the packer does: range_max
    plain, lds01 = _config("dynamic", "medium"), _config("dynamic", "medium")
    lds01.arena.no_return_zero = True
    a, b = VectorArena(plain, 3, seed=5), VectorArena(lds01, 3, seed=5)
    obs_a, _ = a.reset()
    obs_b, _ = b.reset()
    actions = np.random.default_rng(1).integers(0, 7, size=(60, 3))
    saw_no_return = False
    for step in actions:
        np.testing.assert_array_equal(obs_a, obs_b)
        saw_no_return |= bool(np.any(obs_a[:, :360] == np.float32(3.5)))
        obs_a, *_ = a.step(step)
        obs_b, *_ = b.step(step)
    assert saw_no_return


@pytest.mark.parametrize("motion", [False, True])
def test_the_compiled_observation_is_the_numpy_functions_arithmetic(motion):
    """`_observe_kernel` computes what range_and_bearing, to_robot_frame, detect, nearest_clearance,
    track_velocities, nearest_detections and the layout's pack compute, bit for bit (a narrow, noisy
    camera, so every branch counts); with the motion inputs, on each env's own previous frame."""
    config = Config()
    config.arena.stage = "semantic"
    config.arena.detection_fov_deg = 120.0
    config.arena.detection_range = 2.5
    if motion:
        config.arena.observed_humans, config.arena.observed_robots = 3, 2
        config.arena.observed_velocities = True
    arena = config.arena
    env = VectorArena(config, 8, seed=3)
    env.reset()
    actions = np.random.default_rng(1).integers(0, 7, size=(40, 8))
    for a in actions:
        env.step(a)
    scene, layout = env._scene, env.layout
    noise = np.random.default_rng(2).standard_normal((8, scene.circles.shape[1], 2))
    obs = np.empty((8, layout.size), dtype=np.float32)
    outputs = np.empty((5, 8))
    before = tuple(a.copy() for a in env._tracks)
    _observe_kernel(np.arange(8), env._poses, env._goals, env._ranges, scene.circles, scene.human_mask,
                    scene.robot_mask, noise, True, True, env._detection_sigma, env._half_fov, env._detection_range,
                    False, env._dropout, np.ones((1, 1)), arena.robot_radius, layout.goal.start, env._mover_at,
                    env._velocity_at, env._tracks, env.dt, arena.velocity_gate_speed, arena.velocity_smoothing, obs,
                    outputs)

    humans, robots, radii = scene.human_mask, scene.robot_mask, scene.circles[:, :, 2]
    distance, angle = range_and_bearing(env._poses, env._goals)
    relative = to_robot_frame(env._poses, scene.circles[:, :, :2])
    visible, reported = detect(relative, humans | robots, arena.detection_fov_deg, arena.detection_range,
                               noise * arena.detection_noise)
    if not motion:
        seen_human = nearest_clearance(reported, visible & humans, radii, arena.robot_radius)
        seen_robot = nearest_clearance(reported, visible & robots, radii, arena.robot_radius)
        assert np.array_equal(obs, layout.pack(env._ranges, distance, angle, seen_human, seen_robot))
        assert (seen_human[0] < NO_DETECTION_DISTANCE).any()
    else:
        tracked_any = False
        for i in range(8):
            tables = []
            for c, mask in enumerate((visible[i] & humans[i], visible[i] & robots[i])):
                previous = [a[c, i] for a in before[:3]]
                _, _, tracked, velocity = track_velocities(*previous, before[3][c, i], reported[i][mask], env._poses[i],
                                                           env.dt, arena.velocity_gate_speed, arena.velocity_smoothing)
                tracked_any |= tracked.any()
                tables.append(nearest_detections(reported[i][mask], radii[i][mask], arena.robot_radius, velocity,
                                                 tracked, 3 if c == 0 else 2))
            expected = layout.pack(env._ranges[i], distance[i], angle[i], tables[0], tables[1])
            assert np.array_equal(obs[i], expected)
        assert tracked_any
    assert (~visible & (humans | robots)).any()
    goal = nearest_clearance(scene.circles[:, :, :2] - env._goals[:, None, :], humans, radii, arena.robot_radius)[0]
    expected = [nearest_clearance(relative, humans, radii, arena.robot_radius)[0],
                nearest_clearance(relative, robots, radii, arena.robot_radius)[0], distance, angle, goal]
    assert np.array_equal(outputs, np.array(expected))
