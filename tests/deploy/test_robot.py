"""The simulated Burger's drive: the firmware's limits and rounding, acceleration limits, watchdog,
odometry drift."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.config import BridgeConfig
from deploy.bridge.robot import DiffDrive, DriveLimits, WheelOdometry

BURGER = DriveLimits.from_config(BridgeConfig())
UNIT = 1 / 1263.632956882  # [m/s] one Dynamixel velocity unit at the rim, as the firmware converts it


def make_drive() -> DiffDrive:
    return DiffDrive(BURGER, watchdog_s=0.5)


def from_wheels(left_units: int, right_units: int) -> tuple[float, float]:
    """(v, w) of a Burger whose firmware drives its wheels at these Dynamixel velocity units."""
    left, right = left_units * UNIT, right_units * UNIT
    return (left + right) / 2, (right - left) / 0.160


# Wheel units worked out by hand from the sources (turtlebot3_node: int32(x * 100); the firmware:
# constrain to 0.2108 m/s and 2.635 rad/s, wheels v -+ w * 0.08 m, * 1263.63 units per m/s, each
# within +-337, truncated): the seven actions of the action table, and the spec sheet's limits.
@pytest.mark.parametrize("v, w, left, right, clamped", [
    (0.15, 0.0, 189, 189, False),  # Forward: 0.1496 m/s
    (-0.15, 0.0, -189, -189, False),  # Backwards
    (0.0, 0.0, 0, 0, False),  # Stop
    (0.15, 0.75, 113, 265, False),  # Left
    (0.15, -0.75, 265, 113, False),  # Right
    (0.15, 1.5, 37, 337, True),  # Strong Left: the right wheel at its limit (341.2 units asked)
    (0.15, -1.5, 337, 37, True),  # Strong Right
    (0.22, 0.0, 266, 266, True),  # the spec sheet's 0.22 m/s: constrained to 0.2108 m/s
    (0.0, 2.84, -266, 266, True),  # the spec sheet's 2.84 rad/s: constrained to 2.635 rad/s
    (0.22, 2.84, 0, 337, True),  # both: the right wheel clipped, the left one stands
    (0.29, 0.0, 266, 266, True),
    (0.07, 0.29, 60, 116, False),  # 0.29 * 100 = 28.999...: 0.28 rad/s
    (0.219, 0.0, 265, 265, False),  # truncated to 0.21 m/s, within the limit
    (1e300, -1e300, 337, 0, True),  # beyond int32: the Pi's conversion saturates, then the limits
])
def test_commands_drive_the_wheels_as_the_firmware_does(v, w, left, right, clamped):
    ev, ew, was_clamped = BURGER.executed(v, w)
    assert (ev, ew) == pytest.approx(from_wheels(left, right), abs=1e-9)
    assert was_clamped == clamped


def test_a_clipped_wheel_leaves_the_other_so_the_arc_is_not_kept():
    ev, ew, clamped = BURGER.executed(0.15, 1.5)
    assert clamped and ew / ev != pytest.approx(1.5 / 0.15, rel=1e-3)
    assert ev - ew * 0.08 == pytest.approx(37 * UNIT) and ev + ew * 0.08 == pytest.approx(337 * UNIT)


def test_the_effective_limits_are_below_the_spec_sheet():
    straight = BURGER.executed(1.0, 0.0)[0]
    turning = BURGER.executed(0.0, -10.0)[1]
    assert straight == pytest.approx(0.2105, abs=1e-4) and turning == pytest.approx(-2.6313, abs=1e-4)
    for v in np.linspace(-1, 1, 41):
        for w in np.linspace(-5, 5, 41):
            ev, ew, _ = BURGER.executed(float(v), float(w))
            assert abs(ev) <= straight + 1e-12 and abs(ew) <= abs(turning) + 1e-12
            assert max(abs(ev - ew * 0.08), abs(ev + ew * 0.08)) <= 337 * UNIT + 1e-12


def test_without_the_resolutions_commands_are_only_limited():
    exact = DriveLimits.from_config(BridgeConfig(command_resolution=0.0, wheel_velocity_resolution=0.0))
    assert exact.executed(0.15, 0.75) == pytest.approx((0.15, 0.75, False))
    v, w, clamped = exact.executed(0.3, 0.0)
    assert clamped and v == pytest.approx(BridgeConfig().max_linear_velocity) and w == 0.0


def test_commands_are_limited_and_nan_refused():
    drive = make_drive()
    assert drive.command(5.0, -10.0, 0.0) == pytest.approx(from_wheels(337, 0))
    assert drive.clamped == 1 and drive.last_clamped
    drive.command(0.15, 0.0, 0.1)
    assert drive.clamped == 1 and not drive.last_clamped
    drive.command(5.0, -10.0, 0.2)
    for _ in range(200):
        v, w = drive.step(0.05)
    assert (v, w) == pytest.approx(from_wheels(337, 0))
    with pytest.raises(ValueError):
        drive.command(float("nan"), 0.0, 1.0)


def test_acceleration_is_limited():
    drive = make_drive()
    drive.command(0.22, 2.84, 0.0)
    v, w = drive.step(0.05)
    assert math.isclose(v, 2.5 * 0.05) and math.isclose(w, 3.2 * 0.05)
    previous = (v, w)
    for _ in range(40):
        v, w = drive.step(0.05)
        assert v - previous[0] <= 2.5 * 0.05 + 1e-12 and w - previous[1] <= 3.2 * 0.05 + 1e-12
        previous = (v, w)


def test_watchdog_stops_and_commands_resume():
    drive = make_drive()
    drive.command(0.15, 0.0, now_s=0.0)
    t = 0.0
    while not drive.watchdog_expired(t):
        drive.step(0.05)
        t += 0.05
        assert t < 1.0
    assert 0.5 <= t < 0.55 + 1e-9 and drive.watchdog_stops == 1
    for _ in range(20):
        drive.step(0.05)
    assert drive.v == 0.0 and not drive.watchdog_expired(t + 1.0)  # says so once per silence
    drive.command(0.15, 0.0, now_s=t + 1.0)
    drive.step(0.1)
    assert drive.v == pytest.approx(from_wheels(189, 189)[0])


def test_without_a_watchdog_the_last_command_holds_as_on_a_jazzy_burger():
    drive = DiffDrive(BURGER, watchdog_s=0.0)
    drive.command(0.15, 0.0, now_s=0.0)
    for k in range(1, 2000):
        assert not drive.watchdog_expired(k * 0.05)
        drive.step(0.05)
    assert drive.v == pytest.approx(from_wheels(189, 189)[0])


def test_odometry_is_exact_without_drift_and_drifts_with_it():
    exact = WheelOdometry(0.0, 0.0, np.random.default_rng(0))
    for _ in range(100):  # a quarter circle of radius 1 m: v = 0.2, w = 0.2, 7.85 s
        exact.update(0.2, 0.2, math.pi / 2 / 0.2 / 100)
    assert exact.x == pytest.approx(1.0, abs=1e-3) and exact.y == pytest.approx(1.0, abs=1e-3)
    assert exact.theta == pytest.approx(math.pi / 2)
    drifting = WheelOdometry(0.05, 0.05, np.random.default_rng(0))
    for _ in range(400):
        drifting.update(0.2, 0.0, 0.05)
    assert drifting.x != pytest.approx(4.0, abs=1e-6) and drifting.x == pytest.approx(4.0, rel=0.05)
    still = WheelOdometry(0.05, 0.05, np.random.default_rng(0))
    still.update(0.0, 0.0, 0.05)
    assert still.pose == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("v0, w0", [(0.22, 0.0), (0.0, 2.84), (0.22, 2.84), (-0.1, 1.0)])
def test_the_watchdog_brakes_at_full_braking_along_the_arc(v0, w0):
    limits = DriveLimits.from_config(BridgeConfig())
    drive = DiffDrive(limits, watchdog_s=0.5)
    for _ in range(40):
        drive.command(v0, w0, now_s=0.0)
        drive.step(0.05)
    v0, w0, _ = limits.executed(v0, w0)
    assert (drive.v, drive.w) == pytest.approx((v0, w0))
    braking_s = limits.braking_time(v0, w0)
    rim = abs(w0) * limits.wheel_separation / 2
    assert braking_s == pytest.approx(max(abs(v0 - rim), abs(v0 + rim)) / limits.brake_deceleration)
    assert drive.watchdog_expired(0.5)
    t = travelled = turned = 0.0
    while (drive.v, drive.w) != (0.0, 0.0):
        previous = drive.v, drive.w
        v, w = drive.step(0.05)
        t += 0.05
        travelled += abs(v) * 0.05
        turned += abs(w) * 0.05
        assert abs(v) <= abs(previous[0]) and abs(w) <= abs(previous[1])  # never speeds up
        if v0 and w0 and v:
            assert w / v == pytest.approx(w0 / v0)  # stays on its arc
    assert t <= braking_s + 0.05 + 1e-9  # stands within the braking time (in whole ticks)
    assert travelled <= abs(v0) * braking_s / 2 + 1e-9 and turned <= abs(w0) * braking_s / 2 + 1e-9


def test_a_scenario_seeded_by_its_content_gets_the_same_noise_whatever_ran_before():
    """The bridge reseeds the drift and the sensors' noise from each loaded scenario: a scenario's scans,
    detections and odometry do not depend on what the robot did before it; another key, other noise."""
    from common.arena.scenario import generate_scenario
    from common.arena.world import ArenaWorld
    from common.config import Config
    from deploy.bridge.robot import SimulatedRobot, scenario_seed

    config = Config()
    config.arena.stage = "semantic"  # people, for the detections
    config.arena.noise = "medium"
    config.arena.detection_noise = 0.05
    config.bridge.odom_drift_linear = config.bridge.odom_drift_angular = 0.05
    first, second = (generate_scenario(config, np.random.default_rng(s)) for s in (1, 2))

    def robot() -> SimulatedRobot:
        return SimulatedRobot(config, ArenaWorld(config, np.random.default_rng(0)), np.random.default_rng(0),
                              np.random.default_rng(0))

    def drive(r: SimulatedRobot, steps: int) -> list:
        out = []
        for k in range(steps):
            r.drive.command(0.15, 0.3, k * config.arena.dt)
            r.step(config.arena.dt)
            out.append((r.scan(), r.camera(), r.odometry.pose))
        return out

    after_another = robot()
    after_another.load(first, scenario_seed(7, first))
    drive(after_another, 13)
    after_another.load(second, scenario_seed(7, second))
    fresh = robot()
    fresh.load(second, scenario_seed(7, second))
    other_key = robot()
    other_key.load(second, scenario_seed(8, second))
    a, b, c = drive(after_another, 10), drive(fresh, 10), drive(other_key, 10)
    for (scan_a, (goal_a, humans_a, _), pose_a), (scan_b, (goal_b, humans_b, _), pose_b) in zip(a, b, strict=True):
        np.testing.assert_array_equal(scan_a, scan_b)
        assert goal_a == goal_b and pose_a == pose_b
        np.testing.assert_array_equal(humans_a, humans_b)
    assert not np.array_equal(a[0][0], c[0][0])  # the laser noise differs with the key
    assert scenario_seed(7, second) == scenario_seed(7, type(second).from_dict(second.to_dict()))  # content only
