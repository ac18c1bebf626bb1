"""Time as ROS 2 nodes keep it: the bridge's clock, and the clock every agent and planner paces by.

A ROS 2 node's time (rclcpp's RCL_ROS_TIME) is the system clock, unless the node has `use_sim_time`:
then it is the last value published on `/clock`, unknown until the first one. The deploy processes
do the same with `ros.use_sim_time` (`--use-sim-time`):

- false (the default, as on a real robot, which publishes no /clock): every process reads the wall
  clock (`time.time_ns()`); the bridge stands in for a real robot (`BridgeClock` on the wall clock,
  no /clock, stamps are moments already past, time factor 1);
- true (a simulator): the bridge owns simulated time, starting at 0, paced at `bridge.time_factor`
  simulated seconds per wall second (0 = as fast as it can step), and publishes it on `clock`;
  followers wait until the published clock reaches their next control instant.

Agents and planners see either through one interface, `RosClock` (`make_clock` picks one): control
instants, stamps and timeouts all follow it, never the other clock.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Protocol

import zenoh

from common.transport import in_arrival_order, undeclare
from deploy.ros import messages as ros

log = logging.getLogger(__name__)

NS_PER_S = 1_000_000_000
CLOCK_HINT = "a /clock is published on the network (a simulator?): pass --use-sim-time to follow it"


def seconds_to_ns(seconds: float) -> int:
    return int(round(seconds * NS_PER_S))


def check_time_factor(time_factor: float, use_sim_time: bool) -> None:
    """Raise ValueError (naming what is allowed) unless `time_factor` fits the kind of time in use."""
    if time_factor < 0:
        raise ValueError(f"bridge.time_factor must be >= 0 (0 = as fast as possible), got {time_factor:g}")
    if not use_sim_time and time_factor != 1:
        raise ValueError(f"bridge.time_factor {time_factor:g} needs simulated time: on the wall clock (a real "
                         f"robot's time) it must be 1; pass --use-sim-time (ros.use_sim_time=true) to run "
                         f"the simulator on its own clock, published on /clock")


class BridgeClock:
    """The bridge's time: what its messages are stamped with and how its ticks are paced.

    `tick(dt)` advances the time by one tick and returns it; `pace()` follows each tick.
    Simulated time (`use_sim_time`): starts at 0; `tick` is immediate, and `pace` sleeps until the wall
    clock has caught up with `time_factor`, after the tick's messages and its /clock went out, so that
    followers act within the pause. When stepping is slower than requested the clock does not catch
    up in a burst (followers would see compressed time): it re-anchors and counts the overrun.
    Wall clock (a real robot's stand-in): time starts at `time.time_ns()`; `tick` sleeps until the
    wall clock reaches the tick's time, so every stamp is a moment already past when it is published,
    as a driver stamps a measurement; `pace` does nothing. When stepping falls behind (or the system
    clock is set), the time jumps to the wall clock's and the overrun is counted.
    """

    def __init__(self, time_factor: float = 1.0, use_sim_time: bool = True, max_lag_s: float = 0.25):
        check_time_factor(time_factor, use_sim_time)
        self.time_factor = float(time_factor)
        self.use_sim_time = use_sim_time
        self.max_lag_ns = seconds_to_ns(max_lag_s)
        self.now_ns = 0 if use_sim_time else time.time_ns()
        self.start_ns = self.now_ns
        self.overruns = 0  # ticks that found the wall clock more than max_lag_s off schedule
        self._anchor_wall = time.monotonic()
        self._anchor_ns = self.now_ns

    @property
    def now_s(self) -> float:
        return self.now_ns / NS_PER_S

    @property
    def elapsed_s(self) -> float:
        """Seconds of this clock's time since the bridge started."""
        return (self.now_ns - self.start_ns) / NS_PER_S

    def tick(self, dt_s: float) -> int:
        """Advance the time by dt (on the wall clock: wait until it has passed) and return it [ns]."""
        dt_ns = seconds_to_ns(dt_s)
        due = self.now_ns + dt_ns
        if not self.use_sim_time:
            now = time.time_ns()
            if now - due > self.max_lag_ns or due - now > dt_ns + self.max_lag_ns:  # behind, or the clock was set
                self.overruns += 1
                due = now
            while (now := time.time_ns()) < due:
                time.sleep((due - now) / NS_PER_S)
        self.now_ns = due
        return due

    def pace(self) -> None:
        """Simulated time: sleep until the wall clock reaches the current time (scaled by time_factor)."""
        if not self.use_sim_time or self.time_factor == 0:
            return
        due = self._anchor_wall + (self.now_ns - self._anchor_ns) / NS_PER_S / self.time_factor
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif -delay * NS_PER_S > self.max_lag_ns:
            self.overruns += 1
            self._anchor_wall = time.monotonic()
            self._anchor_ns = self.now_ns


class RosClock(Protocol):
    """A node's time, as an agent or planner reads it (`make_clock`)."""

    name: str  # what it follows, for log lines: "the wall clock", "/clock on key 'clock'"

    @property
    def now_ns(self) -> int | None:
        """The current time [ns], None until known (simulated time before the first /clock)."""

    def wait_until(self, t_ns: int, timeout_s: float) -> int | None:
        """Block until the time is >= t_ns and return it, or None after timeout_s of wall time."""

    def close(self) -> None:
        """Stop following (undeclare what it subscribed); a waiting `wait_until` returns None."""


def make_clock(session: zenoh.Session, use_sim_time: bool, key: str = "clock") -> RosClock:
    """The clock of a node with `use_sim_time` as given: `ClockFollower` on `key`, or `WallClock`
    (which still listens on `key`, to say once that a simulator's clock is being ignored)."""
    return ClockFollower(session, key) if use_sim_time else WallClock(session, key)


class WallClock:
    """The system clock (`time.time_ns()`), as a ROS 2 node without use_sim_time reads it.

    It also subscribes to the simulated clock's key: the first valid /clock sample logs `CLOCK_HINT`
    once (a node on the wall clock driving a simulator paced faster than real time would act on
    stale data without knowing why). Waits are bounded in monotonic time, so a system clock set
    back does not block them.
    """

    def __init__(self, session: zenoh.Session, key: str = "clock"):
        self.name = "the wall clock"
        self.clock_seen = False  # a valid /clock sample arrived (and the hint was logged)
        self._closed = threading.Event()
        self._sub = session.declare_subscriber(key, in_arrival_order(self._on_clock))

    @property
    def now_ns(self) -> int:
        return time.time_ns()

    def _on_clock(self, sample: zenoh.Sample) -> None:
        if self.clock_seen:
            return
        try:
            ros.decode_clock(sample.payload.to_bytes())
        except ros.RosDecodeError:
            return  # not a clock: nothing to hint at
        self.clock_seen = True
        log.warning(CLOCK_HINT)

    def wait_until(self, t_ns: int, timeout_s: float) -> int | None:
        deadline = time.monotonic() + timeout_s
        while not self._closed.is_set():
            now = time.time_ns()
            if now >= t_ns:
                return now
            remaining = min((t_ns - now) / NS_PER_S, deadline - time.monotonic())
            if remaining <= 0:
                return None
            self._closed.wait(remaining)
        return None

    def close(self) -> None:
        self._closed.set()
        undeclare(self._sub)


class ClockFollower:
    """Simulated time: follows the published clock (rosgraph_msgs/Clock on `key`).

    The subscriber callback only decodes and notifies a condition variable (no zenoh calls, no
    blocking); `wait_until` is called from the follower's own control thread.
    """

    def __init__(self, session: zenoh.Session, key: str = "clock"):
        self.name = f"/clock on key {key!r}"
        self._cond = threading.Condition()
        self.now_ns: int | None = None  # None until the first clock message
        self.rejected = 0
        self.received = 0
        self._closed = False
        self._sub = session.declare_subscriber(key, in_arrival_order(self._on_clock))

    def _on_clock(self, sample: zenoh.Sample) -> None:
        try:
            t = ros.decode_clock(sample.payload.to_bytes())
        except ros.RosDecodeError:
            self.rejected += 1
            return
        with self._cond:
            self.received += 1
            # Simulated time only moves forward; a smaller value means the bridge restarted.
            self.now_ns = t
            self._cond.notify_all()

    def wait_until(self, t_ns: int, timeout_s: float) -> int | None:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self.now_ns is None or self.now_ns < t_ns:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._closed:
                    return None
                self._cond.wait(remaining)
            return self.now_ns

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        undeclare(self._sub)
