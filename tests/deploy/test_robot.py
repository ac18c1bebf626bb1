"""The simulated Burger's drive: clamping, acceleration limits, watchdog, odometry drift."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.config import BridgeConfig
from deploy.bridge.robot import DiffDrive, DriveLimits, WheelOdometry


def make_drive() -> DiffDrive:
    return DiffDrive(DriveLimits.from_config(BridgeConfig()), watchdog_s=0.5)


def test_commands_are_clamped_to_the_burger_limits():
    drive = make_drive()
    assert drive.command(5.0, -10.0, 0.0) == (0.22, -2.84)
    assert drive.clamped == 1
    for _ in range(200):
        v, w = drive.step(0.05)
        assert abs(v) <= 0.22 and abs(w) <= 2.84
    assert (v, w) == (0.22, -2.84)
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
    assert drive.v == pytest.approx(0.15)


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
