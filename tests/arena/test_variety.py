"""Per-episode variety (common/arena/variety.py, the `arena.variety_*` settings): draws within their ranges and
reproducible per seed, nothing drawn when off, the compiled kernel's per-env camera the same as `detect` per env,
a larger room's observations within the wire's plausibility check, bad ranges refused by name."""

from __future__ import annotations

import json
import math
import re
from types import SimpleNamespace

import numpy as np
import pytest

from common.arena.detection import detect, in_view
from common.arena.env import ArenaEnv
from common.arena.scenario import Scenario, generate_scenario, stage_movers, stage_static_obstacles
from common.arena.variety import base_sensors, behaviour_shares, draw_sensors, episode_arena, half_fov, without_variety
from common.arena.vector import VectorArena, _observe_kernel
from common.config import Config, ConfigError, apply_overrides
from common.geometry import nearest_clearance, range_and_bearing, to_robot_frame
from common.wire import Plausibility, WireError


def _varied(stage: str = "semantic") -> Config:
    config = apply_overrides(Config(), [
        f"arena.stage={stage}",
        "arena.variety_size=[3.5, 6.0]",
        "arena.variety_num_static_obstacles=[0, 12]",
        "arena.variety_num_humans=[0, 4]",
        "arena.variety_human_speed_scale=[0.5, 2.0]",
        'arena.variety_world=["arena", "corridor", "rooms"]',
        "arena.variety_unusual_behaviour=[0.0, 0.8]",
        'arena.variety_noise=["none", "high"]',
        "arena.variety_detection_fov_deg=[60.0, 180.0]",
        "arena.variety_detection_range=[1.0, 3.0]",
        "arena.variety_detection_noise=[0.0, 0.1]",
        "arena.variety_detection_dropout=[0.1, 0.5]",
    ])
    return config.validate()


def test_world_draws_stay_in_range_and_land_in_the_scenario():
    config = _varied()
    rng = np.random.default_rng(7)
    sizes, obstacles, humans, worlds = set(), set(), set(), set()
    for _ in range(40):
        scenario = generate_scenario(config, rng)
        assert Scenario.from_dict(json.loads(json.dumps(scenario.to_dict()))) == scenario  # replays from its JSON
        worlds.add(scenario.world)
        assert 3.5 <= scenario.size <= 6.0
        assert len(scenario.obstacles) <= 12
        people = [m for m in scenario.movers if m.kind == "human"]
        assert len(people) <= 4
        assert all(0.5 * 0.1 <= m.speed <= 2.0 * 0.1 for m in people)  # waypoint humans: human_speed scaled
        assert all(abs(c) <= scenario.size / 2 for m in scenario.movers for c in m.position)
        sizes.add(round(scenario.size, 6))
        obstacles.add(len(scenario.obstacles))
        humans.add(len(people))
    assert len(sizes) > 30 and len(obstacles) > 5 and humans >= {0, 4}
    assert worlds == {"arena", "corridor", "rooms"}
    assert (stage_movers(config.arena), stage_static_obstacles(config.arena)) == (4 + 2, 12)  # buffers: the most


def test_crowd_varies_its_own_room_and_people():
    config = _varied("crowd")
    arena = episode_arena(config.arena, np.random.default_rng(1))
    assert 3.5 <= arena.crowd_size <= 6.0 and arena.size == config.arena.size
    assert 0 <= arena.crowd_num_humans <= 4 and arena.crowd_num_static_obstacles <= 12
    assert config.arena.human_speed_min * 0.5 <= arena.human_speed_min <= config.arena.human_speed_min * 2.0
    assert arena.variety_size == [] and arena.variety_num_humans == []  # the episode's own settings
    unusual = 1.0 - arena.human_behaviours[0]
    assert 0.0 <= unusual <= 0.8 and arena.human_behaviours[1:] == pytest.approx([unusual / 3] * 3)
    assert behaviour_shares([0.5, 0.0, 0.0, 0.0], 0.3) == pytest.approx([0.7, 0.1, 0.1, 0.1])
    assert behaviour_shares([0.7, 0.2, 0.1, 0.0], 0.6) == pytest.approx([0.4, 0.4, 0.2, 0.0])


def test_sensor_draws_stay_in_range():
    arena = _varied().arena
    rng = np.random.default_rng(3)
    draws = [draw_sensors(arena, rng) for _ in range(200)]
    assert {d.noise for d in draws} == {"none", "high"}
    assert all(60.0 <= d.fov_deg <= 180.0 and 1.0 <= d.range_m <= 3.0 and 0.0 <= d.noise_std <= 0.1
               and 0.1 <= d.dropout <= 0.5 for d in draws)


def test_off_draws_nothing_and_is_the_base():
    arena = Config().arena
    rng = np.random.default_rng(5)
    state = rng.bit_generator.state
    assert episode_arena(arena, rng) is arena
    assert draw_sensors(arena, rng) == base_sensors(arena)
    assert rng.bit_generator.state == state


def test_a_varied_run_is_reproducible_per_seed_and_differs_between_seeds():
    config = _varied()
    actions = np.random.default_rng(0).integers(0, 7, size=(300, 4))

    def rollout(seed: int) -> tuple[list, np.ndarray]:
        env = VectorArena(config, 4, seed=seed)
        obs, _ = env.reset()
        frames = [obs.copy()]
        cameras = [env._half_fov.copy()]
        for a in actions:
            obs, *_ = env.step(a)
            frames.append(obs.copy())
            cameras.append(env._half_fov.copy())
        assert all(math.radians(30.0) <= h <= math.radians(90.0) for c in cameras for h in c)
        assert all(1.0 <= r <= 3.0 for r in env._detection_range)
        return frames, np.array(cameras)

    (a, cams_a), (b, cams_b), (c, _) = rollout(11), rollout(11), rollout(12)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert np.array_equal(cams_a, cams_b)
    assert len(np.unique(cams_a)) > 4  # the envs differ, and new episodes draw anew
    assert not all(np.array_equal(x, y) for x, y in zip(a, c, strict=True))


def test_in_view_takes_one_camera_per_row():
    relative = np.random.default_rng(2).uniform(-3, 3, size=(5, 7, 2))
    fov = np.array([30.0, 90.0, 180.0, 359.0, 360.0])
    reach = np.array([1.0, 2.0, 3.0, 4.0, 0.5])
    rows = np.stack([in_view(relative[i:i + 1], fov[i], reach[i])[0] for i in range(5)])
    assert np.array_equal(in_view(relative, fov, reach), rows)


def test_the_kernel_with_a_camera_per_env_is_detect_per_env():
    """Each env's own field of view, range, noise and dropout in `_observe_kernel` are what `detect` gives for
    that env's camera, bit for bit (the nearest seen human and robot of the paper's layout)."""
    config = _varied()
    config.arena.variety_num_humans = [3, 4]
    config.arena.variety_detection_range = [2.5, 5.0]
    config.arena.variety_detection_dropout = [0.3, 0.6]
    config.arena.variety_world = []
    arena = config.arena
    n = 8
    env = VectorArena(config, n, seed=5)
    env.reset()
    for a in np.random.default_rng(1).integers(0, 7, size=(30, n)):
        env.step(a)
    assert len(np.unique(env._half_fov)) == n
    scene, layout = env._scene, env.layout
    noise = np.random.default_rng(2).standard_normal((n, scene.circles.shape[1], 2))
    draws = np.random.default_rng(3).random((n, scene.circles.shape[1]))
    obs = np.empty((n, layout.size), dtype=np.float32)
    outputs = np.empty((5, n))
    _observe_kernel(np.arange(n), env._poses, env._goals, env._ranges, scene.circles, scene.human_mask,
                    scene.robot_mask, noise, True, True, env._detection_sigma, env._half_fov, env._detection_range,
                    True, env._dropout, draws, arena.robot_radius, layout.goal.start, env._mover_at,
                    env._velocity_at, env._tracks, env.dt, arena.velocity_gate_speed, arena.velocity_smoothing, obs,
                    outputs)

    humans, robots, radii = scene.human_mask, scene.robot_mask, scene.circles[:, :, 2]
    distance, angle = range_and_bearing(env._poses, env._goals)
    relative = to_robot_frame(env._poses, scene.circles[:, :, :2])
    hidden = 0
    for i in range(n):
        row = slice(i, i + 1)
        fov = math.degrees(2 * env._half_fov[i])
        missed = draws[row] < env._dropout[i]
        visible, reported = detect(relative[row], (humans | robots)[row], fov, env._detection_range[i],
                                   noise[row] * env._detection_sigma[i], missed)
        seen_human = nearest_clearance(reported, visible & humans[row], radii[row], arena.robot_radius)
        seen_robot = nearest_clearance(reported, visible & robots[row], radii[row], arena.robot_radius)
        expected = layout.pack(env._ranges[row], distance[row], angle[row], seen_human, seen_robot)
        assert np.array_equal(obs[row], expected), f"env {i}"
        hidden += int((missed & in_view(relative[row], fov, env._detection_range[i]) & (humans | robots)[row]).sum())
    assert hidden > 0  # the dropout did hide movers the camera had in view


def test_a_larger_rooms_observations_pass_the_wire_check():
    config = apply_overrides(Config(), ["arena.variety_size=[4.0, 12.0]", "arena.goal_distance_max=12.0",
                                        "arena.variety_detection_range=[2.0, 8.0]"]).validate()
    fixed = apply_overrides(Config(), ["arena.goal_distance_max=12.0"]).validate()
    env = VectorArena(config, 8, seed=2)
    obs, _ = env.reset()
    frames = [obs.copy()]
    for a in np.random.default_rng(4).integers(0, 7, size=(50, 8)):
        obs, *_ = env.step(a)
        frames.append(obs.copy())
    frames = np.concatenate(frames)
    Plausibility.for_config(config, env.layout).check("observation", SimpleNamespace(obs=frames), "obs")
    far = frames[:, env.layout.goal.start].max()
    assert far > math.sqrt(2.0) * 4.0  # a goal no 4 m room has
    with pytest.raises(WireError):  # the base room's bounds would refuse them
        Plausibility.for_config(fixed, env.layout).check("observation", SimpleNamespace(obs=frames), "obs")


@pytest.mark.parametrize("override,named", [
    ("arena.variety_detection_fov_deg=[180.0, 90.0]", "arena.variety_detection_fov_deg must be [] (off) or [lo, hi]"),
    ("arena.variety_num_humans=[1, 2, 3]", "arena.variety_num_humans must be [] (off) or [lo, hi]"),
    ("arena.variety_detection_fov_deg=[90.0, 400.0]", "arena.variety_detection_fov_deg must be > 0 and <= 360"),
    ("arena.variety_detection_dropout=[0.0, 1.5]", "arena.variety_detection_dropout must be >= 0 and <= 1"),
    ("arena.variety_size=[0.0, 4.0]", "arena.variety_size must be > 0"),
    ('arena.variety_noise=["low", "loud"]', "arena.variety_noise = 'loud' is not allowed; allowed: none, low"),
    ("arena.variety_human_speed_scale=[1.0, 20.0]", "arena.variety_human_speed_scale must be >= 0 and <= 10"),
    ("arena.variety_human_speed_scale=[1.0, 6.0]", "arena.variety_human_speed_scale must keep every human speed"),
])
def test_bad_ranges_are_refused_by_name(override, named):
    with pytest.raises(ConfigError, match=re.escape(named)):
        apply_overrides(Config(), [override, "arena.human_speed_max=2.0"]).validate()


def test_the_smallest_room_must_hold_every_world():
    config = apply_overrides(Config(), ["arena.world=corridor", "arena.variety_size=[1.0, 6.0]"])
    with pytest.raises(ConfigError, match="variety_size's smallest room .*corridor_width"):
        config.validate()
    config = apply_overrides(Config(), ['arena.variety_world=["arena", "corridor"]', "arena.corridor_width=5.0"])
    with pytest.raises(ConfigError, match="does not hold the world 'corridor'.*corridor_width"):
        config.validate()
    with pytest.raises(ConfigError, match="arena.variety_world = 'map' is not allowed"):
        apply_overrides(Config(), ['arena.variety_world=["map"]']).validate()


def test_without_variety_plays_the_base_stage_bit_for_bit():
    varied = _varied()
    plain = without_variety(varied.arena)
    assert not any(getattr(plain, name) for name in ("variety_size", "variety_noise", "variety_world",
                                                     "variety_detection_dropout"))
    base = Config()
    base.arena.stage = "semantic"
    stripped = Config()
    stripped.arena = plain
    runs = []
    for config in (base.validate(), stripped.validate(), varied):
        env = VectorArena(config, 2, seed=5)
        obs, _ = env.reset()
        frames = [obs.copy()]
        for _ in range(40):
            obs, *_ = env.step(np.zeros(2, dtype=np.int64))
            frames.append(obs.copy())
        runs.append(np.stack(frames))
    assert np.array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])  # the varied stage is another one


def test_half_fov_of_an_all_round_camera_is_unbounded():
    assert half_fov(360.0) == math.inf and half_fov(90.0) == pytest.approx(math.pi / 4)


@pytest.mark.parametrize("overrides", [
    ["arena.detection_fov_deg=90"],  # one fixed variation, as a --set of the base setting
    ["arena.variety_detection_fov_deg=[60, 180]", 'arena.variety_noise=["none", "high"]', "arena.variety_size=[4, 6]",
     "arena.variety_num_humans=[1, 4]", "arena.variety_detection_dropout=[0, 0.3]"],  # the randomized mix
])
def test_greedy_eval_plays_a_shipped_model_on_a_variation(overrides, capsys):
    from learner.greedy_eval import main

    args = ["--model", "models/semantic.pt", "--episodes", "4", "--num-envs", "2"]
    assert main([*args, *[a for o in overrides for a in ("--set", o)]]) == 0
    assert "semantic: success" in capsys.readouterr().out


def test_env_i_of_a_varied_batch_is_the_single_env_of_its_seed():
    """Every draw comes from env i's own generator: env 2 of a batch seeded 10 plays what ArenaEnv seeded 12
    plays, across episode ends (auto-reset), bit for bit."""
    config = _varied()
    batch = VectorArena(config, 3, seed=10)
    single = ArenaEnv(config)
    obs, _ = batch.reset()
    one, _ = single.reset(seed=12)
    ends = 0
    for a in np.random.default_rng(6).integers(0, 7, size=(300, 3)):
        assert np.array_equal(obs[2], one)
        obs, _, terminated, truncated, _ = batch.step(a)
        one, _, done, cut, _ = single.step(int(a[2]))
        if done or cut:
            one, _ = single.reset()
            ends += 1
        assert (terminated[2] | truncated[2]) == (done or cut)
    assert ends > 0
