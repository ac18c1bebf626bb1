"""Global planner: occupancy grid of the static world, A*, pruning, failures."""

import numpy as np

from common.arena.scenario import Scenario
from deploy.baselines.global_planner import GlobalPlanner, path_length


def _is_free(gp: GlobalPlanner, x: float, y: float) -> bool:
    """A point on the map outside every lethal cell."""
    cell = gp.cell_of(x, y)
    return cell is not None and not gp.lethal[cell]

WALL = [[-0.05, -2.0], [0.05, -2.0], [0.05, 1.0], [-0.05, 1.0]]  # leaves a gap at the top


def test_plan_goes_around_a_wall_and_keeps_out_of_lethal_cells():
    gp = GlobalPlanner.from_geometry((-2, -2, 2, 2), [WALL], [], 0.05, robot_radius=0.11, inflation=0.05)
    result = gp.plan((-1.0, 0.0), (1.0, 0.0))
    assert result.ok
    assert result.path[0].tolist() == [-1.0, 0.0] and result.path[-1].tolist() == [1.0, 0.0]
    assert result.path[:, 1].max() > 1.0 + 0.11  # over the wall's end
    assert path_length(result.path) < 4.5
    # Every point along the pruned path is on a non-lethal cell.
    for a, b in zip(result.path[:-1], result.path[1:], strict=True):
        for t in np.linspace(0, 1, 50):
            assert _is_free(gp, *(a + t * (b - a)))


def test_walled_in_goal_has_no_path_and_goal_in_obstacle_is_named():
    ring = [[[0.5, -0.5], [1.5, -0.5], [1.5, -0.4], [0.5, -0.4]], [[0.5, 0.4], [1.5, 0.4], [1.5, 0.5], [0.5, 0.5]],
            [[0.5, -0.5], [0.6, -0.5], [0.6, 0.5], [0.5, 0.5]], [[1.4, -0.5], [1.5, -0.5], [1.5, 0.5], [1.4, 0.5]]]
    gp = GlobalPlanner.from_geometry((-2, -2, 2, 2), ring, [[-1.0, 1.0, 0.3]], 0.05, 0.11, 0.05)
    assert gp.plan((-1.0, 0.0), (1.0, 0.0)).reason == "no path"
    assert gp.plan((-1.0, 0.0), (-1.0, 1.0)).reason == "goal in obstacle"
    assert gp.plan((-1.0, 0.0), (3.0, 0.0)).reason == "outside map"


def test_from_scenario_uses_static_obstacles_only():
    scenario = Scenario.from_dict({
        "size": 4.0, "obstacles": [{"kind": "circle", "center": [0.0, 0.0], "radius": 0.3}],
        "movers": [{"kind": "human", "radius": 0.2, "position": [1.0, 1.0], "heading": 0.0, "speed": 0.1,
                    "seed": 1}],
        "robot_pose": [-1.0, 0.0, 0.0], "goal": [1.0, 0.0]})
    gp = GlobalPlanner.from_scenario(scenario, 0.05, 0.11, 0.05)
    assert not _is_free(gp, 0.0, 0.0) and not _is_free(gp, 0.35, 0.0)
    assert _is_free(gp, 1.0, 1.0)  # the human is not on the pre-built map
    assert not _is_free(gp, -1.95, 0.0)  # walls are
    marked = gp.with_points(np.array([[1.0, 1.0]]), 0.05)
    assert not _is_free(marked, 1.0, 1.0) and _is_free(gp, 1.0, 1.0)
