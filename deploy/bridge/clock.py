"""The simulated clock: the bridge owns it, publishes it on `clock`, and every follower paces by it.

Semantics (as ROS 2 `use_sim_time`): simulated time starts at 0 when the bridge starts and only
moves forward, in the bridge's ticks. With `time_factor` 1 a simulated second takes a wall second;
with 10 it takes 0.1 s; 0 means "as fast as the bridge can step" (no sleeping; followers then see
time jump and are only useful open-loop). Followers never use the wall clock for control: they wait
until the published clock reaches their next control instant (`ClockFollower.wait_until`).
"""

from __future__ import annotations

import threading
import time

import zenoh

from deploy.ros import messages as ros

NS_PER_S = 1_000_000_000


def seconds_to_ns(seconds: float) -> int:
    return int(round(seconds * NS_PER_S))


class SimClock:
    """The simulated time of the bridge, advanced in ticks and paced against the wall clock.

    `tick(dt)` advances simulated time; `pace()` sleeps until the wall clock has caught up with
    `time_factor`. When stepping is slower than requested the clock does not try to catch up in a
    burst (followers would see compressed time); it re-anchors and counts the overrun instead.
    """

    def __init__(self, time_factor: float = 1.0, max_lag_s: float = 0.25):
        if time_factor < 0:
            raise ValueError(f"time_factor must be >= 0 (0 = as fast as possible), got {time_factor}")
        self.time_factor = float(time_factor)
        self.max_lag_s = max_lag_s
        self.now_ns = 0
        self.overruns = 0  # ticks that started later than max_lag_s behind schedule
        self._anchor_wall = time.monotonic()
        self._anchor_sim_ns = 0

    @property
    def now_s(self) -> float:
        return self.now_ns / NS_PER_S

    def tick(self, dt_s: float) -> int:
        """Advance simulated time by dt and return the new time in nanoseconds."""
        self.now_ns += seconds_to_ns(dt_s)
        return self.now_ns

    def pace(self) -> None:
        """Sleep until the wall clock reaches the current simulated time (scaled by time_factor)."""
        if self.time_factor == 0:
            return
        due = self._anchor_wall + (self.now_ns - self._anchor_sim_ns) / NS_PER_S / self.time_factor
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif -delay > self.max_lag_s:
            self.overruns += 1
            self._anchor_wall = time.monotonic()
            self._anchor_sim_ns = self.now_ns


class ClockFollower:
    """Follows the published simulated clock (rosgraph_msgs/Clock on `key`).

    The subscriber callback only decodes and notifies a condition variable (no zenoh calls, no
    blocking); `wait_until` is called from the follower's own control thread.
    """

    def __init__(self, session: zenoh.Session, key: str = "clock"):
        self._cond = threading.Condition()
        self.now_ns: int | None = None  # None until the first clock message
        self.rejected = 0
        self.received = 0
        self._sub = session.declare_subscriber(key, self._on_clock)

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
        """Block until simulated time >= t_ns; returns it, or None after timeout_s of wall time."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self.now_ns is None or self.now_ns < t_ns:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)
            return self.now_ns

    def close(self) -> None:
        self._sub.undeclare()
