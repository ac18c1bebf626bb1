"""Scenario generation (the stages' randomization) and its JSON form."""

import json
import math

import numpy as np
import pytest

from common.arena.scenario import MoverSpec, Obstacle, Scenario, generate_scenario
from common.config import Config


def _config(stage: str) -> Config:
    config = Config()
    config.arena.stage = stage
    return config


@pytest.mark.parametrize("stage", ["static", "dynamic", "semantic"])
def test_generated_stage_keeps_robot_and_goal_free_and_everything_inside(stage):
    config = _config(stage)
    arena = config.arena
    half = arena.size / 2
    rng = np.random.default_rng(3)
    for _ in range(30):
        scenario = generate_scenario(config, rng)
        rx, ry, _ = scenario.robot_pose
        assert (rx, ry) == (0.0, 0.0)  # no pose given: the centre
        gx, gy = scenario.goal
        assert arena.goal_distance_min <= math.hypot(gx - rx, gy - ry) <= arena.goal_distance_max
        assert abs(gx) < half - arena.robot_radius and abs(gy) < half - arena.robot_radius
        assert len(scenario.obstacles) == arena.num_static_obstacles
        for obstacle in scenario.obstacles:
            cx, cy, r = obstacle.bounding_circle()
            assert math.hypot(cx - rx, cy - ry) > r + arena.robot_radius
            assert math.hypot(cx - gx, cy - gy) > r + arena.robot_radius + arena.goal_radius
            assert abs(cx) <= half and abs(cy) <= half
            if obstacle.kind == "polygon":
                assert 3 <= len(obstacle.vertices) <= 6
        kinds = [m.kind for m in scenario.movers]
        expected = {"static": [], "dynamic": ["obstacle"] * arena.num_dynamic_obstacles,
                    "semantic": ["human"] * arena.num_humans + ["robot"] * arena.num_robots}[stage]
        assert kinds == expected
        for mover in scenario.movers:
            x, y = mover.position
            assert abs(x) + mover.radius < half and abs(y) + mover.radius < half
            assert math.hypot(x - rx, y - ry) > mover.radius + arena.robot_radius
            for obstacle in scenario.obstacles:
                cx, cy, r = obstacle.bounding_circle()
                assert math.hypot(x - cx, y - cy) > r + mover.radius


def test_polygons_are_convex():
    rng = np.random.default_rng(5)
    config = _config("static")
    for _ in range(20):
        for obstacle in generate_scenario(config, rng).obstacles:
            if obstacle.kind != "polygon":
                continue
            v = np.asarray(obstacle.vertices)
            edges = np.roll(v, -1, axis=0) - v
            cross = edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1] - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]
            assert np.all(cross > 0) or np.all(cross < 0)


def test_given_robot_pose_is_kept_and_nothing_spawns_on_it():
    config = _config("semantic")
    rng = np.random.default_rng(1)
    pose = (1.2, -1.1, 0.5)
    scenario = generate_scenario(config, rng, robot_pose=pose)
    assert scenario.robot_pose == pose
    for mover in scenario.movers:
        assert math.hypot(mover.position[0] - 1.2, mover.position[1] + 1.1) > mover.radius + 0.11


def test_same_rng_same_scenario_and_json_round_trip():
    config = _config("semantic")
    a = generate_scenario(config, np.random.default_rng(9))
    b = generate_scenario(config, np.random.default_rng(9))
    assert a.to_dict() == b.to_dict()
    text = json.dumps(a.to_dict())
    assert Scenario.from_dict(json.loads(text)).to_dict() == a.to_dict()


def test_bad_scenario_input_names_allowed_values():
    with pytest.raises(ValueError, match="allowed: polygon, circle"):
        Obstacle.from_dict({"kind": "star"})
    with pytest.raises(ValueError, match="allowed: obstacle, human, robot"):
        MoverSpec.from_dict({"kind": "dog", "radius": 0.1, "position": [0, 0], "speed": 0.1, "seed": 1})
    with pytest.raises(ValueError, match="allowed: static, dynamic, semantic"):
        generate_scenario(_config("maze"), np.random.default_rng(0))
