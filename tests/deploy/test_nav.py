"""The traditional stack in closed loop with the real ArenaWorld: around a wall; failing cleanly."""

from common.arena.scenario import Obstacle, Scenario
from common.config import Config
from deploy.baselines.controllers import DwaController, NavController
from deploy.evaluation.direct import run_direct
from deploy.evaluation.metrics import run_metrics


def _wall_scenario() -> Scenario:
    wall = Obstacle(kind="polygon", vertices=[[-0.05, -2.0], [0.05, -2.0], [0.05, 0.9], [-0.05, 0.9]])
    return Scenario(size=4.0, obstacles=[wall], movers=[], robot_pose=(-0.8, -0.5, 0.0), goal=(0.8, -0.5))


def test_nav_goes_around_a_wall_blocking_the_straight_line():
    config = Config()
    config.evaluation.time_limit_s = 40.0
    scenario = _wall_scenario()
    m = run_metrics(run_direct(NavController(config), scenario, config, "around"))
    assert m.outcome == "goal"
    assert m.obstacles_hit == 0
    assert m.path_length > 3.0  # up to the gap above y = 0.9 and back down, not 1.6 m straight


def test_dwa_alone_does_not_find_the_way_around():
    config = Config()
    config.evaluation.time_limit_s = 15.0
    m = run_metrics(run_direct(DwaController(config), _wall_scenario(), config, "around"))
    assert m.outcome == "timeout"


def test_nav_fails_cleanly_when_goal_is_walled_in():
    config = Config()
    box = [[[0.4, -0.5], [1.2, -0.5], [1.2, -0.4], [0.4, -0.4]], [[0.4, 0.4], [1.2, 0.4], [1.2, 0.5], [0.4, 0.5]],
           [[0.4, -0.5], [0.5, -0.5], [0.5, 0.5], [0.4, 0.5]], [[1.1, -0.5], [1.2, -0.5], [1.2, 0.5], [1.1, 0.5]]]
    scenario = Scenario(size=4.0, obstacles=[Obstacle(kind="polygon", vertices=v) for v in box], movers=[],
                        robot_pose=(-1.0, 0.0, 0.0), goal=(0.8, 0.0))
    controller = NavController(config)
    traj = run_direct(controller, scenario, config, "boxed")
    m = run_metrics(traj)
    assert m.outcome == "no_path" and not m.success
    assert m.steps == 1  # stopped at once, without moving
    assert controller.stack.failed.reason == "no path"
