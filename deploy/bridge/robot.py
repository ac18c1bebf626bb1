"""The simulated Turtlebot3 Burger: its drive, its wheel odometry, and the robot in its world.

`DiffDrive` turns velocity commands into the velocities the base actually executes, as a ROS 2
Jazzy Burger's software does (`DriveLimits.executed`, the steps and their sources in `common/robot.py`):
the command truncated to turtlebot3_node's 0.01 steps, constrained to the firmware's velocity limits
(0.2108 m/s, 2.635 rad/s), split into wheel rim speeds, each wheel clipped to its limit (0.2667 m/s; the
other wheel keeps its speed, so the arc is not kept) and truncated to a whole Dynamixel velocity unit.
The executed velocity approaches that target no faster than the acceleration limits allow (the
motors' response; the firmware sets no acceleration profile), and without a command for `watchdog_s`
of simulated time the base brakes to a stop at its full braking (says so once; a new command resumes
driving): the faster wheel's rim decelerates at `brake_deceleration` and the other in proportion, so
the robot stops along the arc it was driving, from any velocity in
max(|v - w s/2|, |v + w s/2|) / brake_deceleration (s the wheel separation). With `watchdog_s` 0
there is no watchdog, as on a Jazzy Burger, which keeps driving at its last command.
`WheelOdometry` integrates the executed velocities with multiplicative noise, so the odometry
pose drifts away from the true pose as a real robot's does. The world moves the true pose.
`SimulatedRobot` is the three together with the laser: the one simulator that both the bridge (over
zenoh, every tick) and the evaluation's direct mode (in-process, every control instant) step.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass

import numpy as np

from common.arena.detection import detect
from common.arena.laser import cast_scan, laser_poses
from common.arena.noise import apply_noise, report_no_return_as_zero
from common.arena.scenario import Scenario
from common.arena.world import MOVER_CODE, ArenaWorld
from common.config import BridgeConfig, Config
from common.geometry import point_to_robot_frame, to_robot_frame, wrap_angle

_F32 = np.float32  # the OpenCR firmware computes in single precision


@dataclass(frozen=True)
class DriveLimits:
    """The drive's limits; the defaults (BridgeConfig's) are a Jazzy Burger's, `common/robot.py`."""

    command_resolution: float  # [m/s, rad/s] cmd_vel truncated towards zero to this step; 0 = exact
    max_linear_velocity: float  # [m/s] the firmware's constrain of the linear command
    max_angular_velocity: float  # [rad/s] the firmware's constrain of the angular command
    max_wheel_velocity: float  # [m/s] each wheel's rim speed is clipped to this
    wheel_velocity_resolution: float  # [m/s] each wheel's rim speed truncated to this step; 0 = exact
    wheel_separation: float  # [m]
    max_linear_acceleration: float  # [m/s^2]
    max_angular_acceleration: float  # [rad/s^2]
    brake_deceleration: float  # [m/s^2] of the faster wheel's rim, in the watchdog's stop

    @classmethod
    def from_config(cls, bridge: BridgeConfig) -> DriveLimits:
        return cls(bridge.command_resolution, bridge.max_linear_velocity, bridge.max_angular_velocity,
                   bridge.max_wheel_velocity, bridge.wheel_velocity_resolution, bridge.wheel_separation,
                   bridge.max_linear_acceleration, bridge.max_angular_acceleration, bridge.brake_deceleration)

    def executed(self, v: float, w: float) -> tuple[float, float, bool]:
        """The (v [m/s], w [rad/s]) the base drives for the finite command (v, w), and whether a limit
        (not a resolution) changed it. Step by step what turtlebot3_node and the firmware compute:

        >>> from common.config import BridgeConfig
        >>> burger = DriveLimits.from_config(BridgeConfig())
        >>> [round(x, 4) for x in burger.executed(0.15, 1.5)[:2]]  # the right wheel clipped at 337 units
        [0.148, 1.4838]
        >>> [round(x, 4) for x in burger.executed(0.22, 0.0)[:2]] + [burger.executed(0.22, 0.0)[2]]
        [0.2105, 0.0, True]
        """
        if self.command_resolution > 0:  # turtlebot3_node: int32(x * 100); the firmware: n * 0.01f
            step = _F32(self.command_resolution)
            v = _F32(_int32(v * (1.0 / self.command_resolution))) * step
            w = _F32(_int32(w * (1.0 / self.command_resolution))) * step
        v, w = _F32(v), _F32(w)
        cv = min(max(v, -_F32(self.max_linear_velocity)), _F32(self.max_linear_velocity))
        cw = min(max(w, -_F32(self.max_angular_velocity)), _F32(self.max_angular_velocity))
        half = cw * _F32(self.wheel_separation) / _F32(2)
        left, left_clipped = self._wheel(cv - half)
        right, right_clipped = self._wheel(cv + half)
        clamped = bool(cv != v or cw != w or left_clipped or right_clipped)
        return (left + right) / 2, (right - left) / self.wheel_separation, clamped

    def _wheel(self, rim: np.float32) -> tuple[float, bool]:
        """A wheel's rim speed [m/s] as the firmware drives it (truncated to whole units, then within
        +-max_wheel_velocity: the firmware's integral limit gives the same either way round)."""
        if self.wheel_velocity_resolution > 0:
            units = int(rim * _F32(1.0 / self.wheel_velocity_resolution))  # C: (int32_t) truncates
            speed = units * self.wheel_velocity_resolution
        else:
            speed = float(rim)
        limited = min(max(speed, -self.max_wheel_velocity), self.max_wheel_velocity)
        return limited, limited != speed

    def braking_time(self, v: float, w: float) -> float:
        """[s] the watchdog's stop takes from (v, w): the faster wheel's rim speed over the braking deceleration."""
        rim = abs(w) * self.wheel_separation / 2
        return max(abs(v - rim), abs(v + rim)) / self.brake_deceleration


class DiffDrive:
    """Commanded (v, w) -> executed (v, w) for one differential-drive base."""

    def __init__(self, limits: DriveLimits, watchdog_s: float = 0.5):
        self.limits = limits
        self.watchdog_s = watchdog_s  # 0 = none
        self.v = 0.0  # executed velocities
        self.w = 0.0
        self.target_v = 0.0  # last accepted command, as the firmware drives it
        self.target_w = 0.0
        self.last_command_s: float | None = None
        self.stopped_by_watchdog = False
        self.commands = 0
        self.clamped = 0  # commands a limit changed (the resolutions alone do not count)
        self.last_clamped = False  # whether a limit changed the last command
        self.watchdog_stops = 0

    def command(self, v: float, w: float, now_s: float) -> tuple[float, float]:
        """Accept a command at simulated time now_s; returns the (v, w) the firmware makes of it
        (`DriveLimits.executed`). Raises on NaN/inf."""
        if not (math.isfinite(v) and math.isfinite(w)):
            raise ValueError(f"velocity command must be finite, got v={v}, w={w}")
        tv, tw, self.last_clamped = self.limits.executed(v, w)
        self.clamped += self.last_clamped
        self.target_v, self.target_w = tv, tw
        self.last_command_s = now_s
        self.commands += 1
        self.stopped_by_watchdog = False
        return tv, tw

    def watchdog_expired(self, now_s: float) -> bool:
        """True once (per silence) when no command has come for watchdog_s; the target becomes 0.
        Never with watchdog_s 0."""
        if self.stopped_by_watchdog or self.last_command_s is None or self.watchdog_s <= 0:
            return False
        if now_s - self.last_command_s < self.watchdog_s:
            return False
        self.stopped_by_watchdog = True
        self.watchdog_stops += 1
        self.target_v = self.target_w = 0.0
        return True

    def step(self, dt: float) -> tuple[float, float]:
        """Advance the executed velocities towards the target within the acceleration limits, or brake
        (the watchdog's stop): both velocities shrink in proportion, to zero after `braking_time`."""
        lim = self.limits
        if self.stopped_by_watchdog:
            remaining = lim.braking_time(self.v, self.w)
            keep = max(0.0, 1.0 - dt / remaining) if remaining > 0 else 0.0
            self.v, self.w = self.v * keep, self.w * keep
            return self.v, self.w
        self.v = _approach(self.v, self.target_v, lim.max_linear_acceleration * dt)
        self.w = _approach(self.w, self.target_w, lim.max_angular_acceleration * dt)
        return self.v, self.w

    def stop_now(self) -> None:
        """An immediate stop (a reset of the world), not a commanded deceleration."""
        self.v = self.w = self.target_v = self.target_w = 0.0
        self.last_command_s = None
        self.stopped_by_watchdog = False


def _int32(x: float) -> int:
    """C++'s static_cast<int32_t>(x) on the robot's computer (a Raspberry Pi, aarch64, whose conversion
    truncates towards zero and saturates at the int32 range)."""
    return min(max(math.trunc(x), -(2**31)), 2**31 - 1)


def _approach(value: float, target: float, max_delta: float) -> float:
    return value + min(max(target - value, -max_delta), max_delta)


class WheelOdometry:
    """Dead reckoning from the executed wheel velocities with relative noise (drift).

    Each step's travelled distance and heading change are scaled by (1 + N(0, drift)), so the
    error grows with the distance driven and is zero while the robot stands still.
    """

    def __init__(self, drift_linear: float, drift_angular: float, rng: np.random.Generator):
        self.drift_linear = drift_linear
        self.drift_angular = drift_angular
        self.rng = rng
        self.reset()

    def reset(self) -> None:
        self.x = self.y = self.theta = 0.0
        self.v = self.w = 0.0

    @property
    def pose(self) -> tuple[float, float, float]:
        return self.x, self.y, self.theta

    def update(self, v: float, w: float, dt: float) -> None:
        ds = v * dt
        dtheta = w * dt
        if ds:
            ds *= 1.0 + self.drift_linear * self.rng.standard_normal()
        if dtheta:
            dtheta *= 1.0 + self.drift_angular * self.rng.standard_normal()
        # midpoint integration: exact enough for 0.05 s steps
        mid = self.theta + 0.5 * dtheta
        self.x += ds * math.cos(mid)
        self.y += ds * math.sin(mid)
        self.theta = wrap_angle(self.theta + dtheta)
        self.v = ds / dt if dt > 0 else 0.0
        self.w = dtheta / dt if dt > 0 else 0.0


class SimulatedRobot:
    """A Burger (drive, wheel odometry, laser) in an `ArenaWorld`, stepped by its owner.

    The owner commands (`drive.command`), steps (`step`) and reads the sensors (`scan`, `odometry`);
    the world is `world`. Against an obstacle the base stops: the world keeps the robot at its last
    free pose, the executed velocity drops to 0 and the wheels (so the odometry) do not turn.

    Args:
        config: the Config (`bridge`: drive limits, watchdog, odometry drift, the camera's marker noise
            and dropouts; `arena`: the laser, its noise, the pose-estimation detections).
        world: the world to drive in (its own generator moves the movers).
        odometry_rng: the generator of the odometry drift.
        sensor_rng: the generator of the laser noise and of the camera's noise and dropouts.
    """

    def __init__(self, config: Config, world: ArenaWorld, odometry_rng: np.random.Generator,
                 sensor_rng: np.random.Generator):
        b = config.bridge
        self.arena = config.arena
        self.bridge = b
        self.world = world
        self.drive = DiffDrive(DriveLimits.from_config(b), b.watchdog_s)
        self.odometry = WheelOdometry(b.odom_drift_linear, b.odom_drift_angular, odometry_rng)
        self.sensor_rng = sensor_rng

    def load(self, scenario: Scenario, noise_seed: int | None = None) -> None:
        """A new world: the base stands still and the odometry starts at the origin (a fresh bring-up).

        With `noise_seed` (`scenario_seed`) the odometry's drift and the sensors' noise and dropouts
        start new streams from it, so the same scenario gets the same noise whatever ran before it."""
        self.world.load(scenario)
        self.drive.stop_now()
        self.odometry.reset()
        if noise_seed is not None:
            odometry, sensors = np.random.SeedSequence(noise_seed).spawn(2)
            self.odometry.rng = np.random.default_rng(odometry)
            self.sensor_rng = np.random.default_rng(sensors)

    def step(self, dt: float) -> bool:
        """Drive for dt seconds (acceleration limits, world, odometry); returns whether it collides."""
        v, w = self.drive.step(dt)
        colliding = self.world.advance(v, w, dt)
        if colliding:
            self.drive.v = self.drive.w = 0.0
            v = w = 0.0
        self.odometry.update(v, w, dt)
        return colliding

    def scan(self) -> np.ndarray:
        """The laser's ranges, (num_beams,) float32: cast from where the laser sits on the robot at its true
        pose (`arena.laser_offset_x`), with the `arena.noise` level's noise, and no return read 0.0 as the
        LDS-01 reports it when `arena.no_return_zero` is set."""
        a = self.arena
        segments, circles = self.world.geometry()
        laser = laser_poses(np.array([self.world.robot_pose], dtype=np.float64), a.laser_offset_x)[0]
        ranges = cast_scan(laser, segments, circles, a.num_beams, a.range_min, a.range_max)
        ranges = apply_noise(ranges, a.noise, self.sensor_rng, a.range_min, a.range_max)
        return report_no_return_as_zero(ranges, a.range_max) if a.no_return_zero else ranges

    def camera(self, marker_dropout: bool = True) -> tuple[tuple[float, float] | None, np.ndarray, np.ndarray]:
        """The top-down camera's marker detection of the goal (robot frame, None when it drops out, which
        it does only with `marker_dropout`) and the pose-estimation module's visible humans and robots,
        (H, 2) and (R, 2) in the robot frame."""
        b, a, rng = self.bridge, self.arena, self.sensor_rng
        goal = None
        if rng.random() >= (b.marker_dropout if marker_dropout else 0.0):
            gx, gy = point_to_robot_frame(self.world.robot_pose, self.world.goal)
            goal = (gx + rng.normal(0.0, b.marker_noise), gy + rng.normal(0.0, b.marker_noise))
        circles = np.asarray(self.world.mover_circles, dtype=np.float64).reshape(1, -1, 3)
        relative = to_robot_frame(np.array([self.world.robot_pose], dtype=np.float64), circles[:, :, :2])
        noise = rng.normal(0.0, a.detection_noise, size=relative.shape) if a.detection_noise > 0 else None
        codes = np.asarray(self.world.mover_codes).reshape(1, -1)
        humans, robots = codes == MOVER_CODE["human"], codes == MOVER_CODE["robot"]
        visible, reported = detect(relative, humans | robots, a.detection_fov_deg, a.detection_range, noise)
        return goal, reported[visible & humans], reported[visible & robots]


def scenario_seed(key: int, scenario: Scenario) -> int:
    """The seed of a scenario's noise: its JSON's content (the same world, the same seed) and `key`
    (the bridge's own, from its --seed: another bridge seed, other noise)."""
    content = json.dumps(scenario.to_dict(), sort_keys=True).encode()
    digest = hashlib.blake2b(content, digest_size=8, key=key.to_bytes(8, "little")).digest()
    return int.from_bytes(digest, "little")
