"""Metrics on a hand-made trajectory and Wilson intervals against known values."""

import math

import numpy as np
import pytest

from deploy.evaluation.metrics import (
    RunMetrics,
    Trajectory,
    aggregate,
    markdown_table,
    rising_edges,
    run_metrics,
    wilson_interval,
)


def test_hand_made_trajectory():
    # A 3-4-5 right angle: 3 m along x, then 4 m along y, 8 steps 1 s apart.
    xy = [[0, 0], [1, 0], [2, 0], [3, 0], [3, 1], [3, 2], [3, 3], [3, 4]]
    contact = [0, 1, 1, 0, 0, 1, 0, 1]  # three separate contacts
    human = [2.0, 0.9, 0.6, 0.5, 0.8, 0.65, 1.0, 1.2]  # two separate stretches below 0.7, 3 steps
    robot = [10.0] * 8  # no robot in this world
    traj = Trajectory(t=np.arange(8.0), xy=xy, contact=contact, human_clearance=human, robot_clearance=robot,
                      outcome="goal")
    m = run_metrics(traj)
    assert m.success and m.path_length == pytest.approx(7.0)
    assert m.time_to_goal == pytest.approx(7.0)
    assert m.obstacles_hit == 3
    assert m.min_human_clearance == pytest.approx(0.5)
    assert m.human_violation_steps == 3 and m.human_violation_events == 2
    assert math.isnan(m.min_robot_clearance) and m.robot_violation_steps == 0
    failed = run_metrics(Trajectory(t=np.arange(8.0), xy=xy, contact=contact, human_clearance=human,
                                    robot_clearance=robot, outcome="timeout"))
    assert not failed.success and math.isnan(failed.time_to_goal)


def test_rising_edges():
    assert rising_edges([]) == 0
    assert rising_edges([1, 1, 0, 1]) == 2
    assert rising_edges([0, 0]) == 0


def test_wilson_interval_known_values():
    # Reference values (e.g. statsmodels proportion_confint(method="wilson")).
    low, high = wilson_interval(25, 30)
    assert low == pytest.approx(0.6644, abs=1e-4) and high == pytest.approx(0.9266, abs=1e-4)
    low, high = wilson_interval(0, 10)
    assert low == 0.0 and high == pytest.approx(0.2775, abs=1e-4)
    low, high = wilson_interval(10, 10)
    assert low == pytest.approx(0.7225, abs=1e-4) and high == pytest.approx(1.0)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_aggregate_and_table():
    def run(success: bool, length: float, hits: int) -> RunMetrics:
        return RunMetrics(success, "goal" if success else "timeout", 10.0 if success else math.nan, 10.0, length,
                          hits, 1.0, math.nan, 2, 1, 0, 0, 100)

    s = aggregate("dwa", [run(True, 2.0, 0), run(True, 4.0, 1), run(False, 9.0, 2)])
    assert s.runs == 3 and s.successes == 2 and s.error_rate == pytest.approx(1 / 3)
    assert s.distance_mean == pytest.approx(3.0)  # successful runs only
    assert s.obstacles_hit_total == 3
    assert s.human_violation_step_rate == pytest.approx(6 / 300)
    table = markdown_table([s])
    assert "| Error rate | 33.33 % (1/3) |" in table
