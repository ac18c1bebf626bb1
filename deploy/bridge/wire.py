"""`RosWire`: the one place every ROS sample of a deploy process passes, out or in.

Publishing goes through `RosWire.publish`; a received sample that was accepted (decoded and valid)
is handed to `RosWire.received`. Both call every tap with a `WireSample`, so recording every topic
(MCAP, issue 7) is one tap: `wire.taps.append(recorder.write)`. Taps run on the thread that
publishes or accepts (the bridge's main loop, the agent's callbacks) and must be quick and not
call zenoh; a tap that raises is removed and logged, it never stops the process.

Every ROS topic the wire advertises, and every one the process says it `subscribes`, is announced
with a zenoh-bridge-ros2dds liveliness token (`deploy.ros.graph`) of its type and QoS, so a ROS 2
host behind that bridge lists it. A TRANSIENT_LOCAL topic (`/tf_static`) goes out on zenoh's
advanced publisher with a cache of its history depth, as zenoh-bridge-ros2dds serves such topics:
a subscriber that joins later (or a remote bridge's route for a TRANSIENT_LOCAL reader) gets the
last samples from that cache.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh
from zenoh import ext

from common.transport import undeclare
from deploy.ros.graph import DEFAULT_QOS, Qos, RosGraph

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WireSample:
    direction: str  # "out" (published here) or "in" (received and accepted here)
    key: str  # the zenoh key expression, e.g. tb3_0/scan
    msgtype: str  # the ROS 2 type, e.g. sensor_msgs/msg/LaserScan, or "json" for the sim/* keys
    payload: bytes  # CDR (with its encapsulation header), or UTF-8 JSON
    sim_time_ns: int  # the time the sample belongs to, on the process's ROS clock (simulated with use_sim_time)
    wall_time_ns: int  # time.time_ns() when it passed here


Tap = Callable[[WireSample], None]


class RosWire:
    """Declared publishers of one zenoh session, their liveliness tokens, and the taps that see every sample."""

    def __init__(self, session: zenoh.Session):
        self.session = session
        self.taps: list[Tap] = []
        self.graph = RosGraph(session)
        self._publishers: dict[str, tuple[zenoh.Publisher | ext.AdvancedPublisher, str]] = {}
        self._lock = threading.Lock()

    def advertise(self, key: str, msgtype: str, encoding: zenoh.Encoding = zenoh.Encoding.APPLICATION_CDR,
                  qos: Qos | None = DEFAULT_QOS) -> None:
        """Declare the publisher of `key` (BLOCK: nothing is lost on the way) and announce it with
        `qos`; `qos=None` for a key that is not a ROS topic (no token).

        Not `express`: zenoh batches what is put while its link is busy (a bridge tick's odom, tf,
        clock and camera samples) into one write, at about half the CPU per put and no added
        round-trip delay (`bench/zenoh_put.py`; figures in docs/benchmarks.md)."""
        options = dict(encoding=encoding, congestion_control=zenoh.CongestionControl.BLOCK,
                       reliability=zenoh.Reliability.RELIABLE)
        if qos is not None and qos.transient_local:
            depth = qos.history[1] if qos.history is not None else 1
            pub = ext.declare_advanced_publisher(self.session, key, cache=ext.CacheConfig(max_samples=depth),
                                                 publisher_detection=True, **options)
        else:
            pub = self.session.declare_publisher(key, **options)
        self._publishers[key] = (pub, msgtype)
        if qos is not None:
            self.graph.publisher(key, msgtype, qos)

    def subscribes(self, key: str, msgtype: str, qos: Qos = DEFAULT_QOS) -> None:
        """Announce that this process subscribes `key` as `msgtype` (the subscriber itself is the caller's)."""
        self.graph.subscriber(key, msgtype, qos)

    def publish(self, key: str, payload: bytes, sim_time_ns: int, attachment: bytes | None = None) -> None:
        pub, msgtype = self._publishers[key]
        pub.put(payload, attachment=attachment)
        self._tap(WireSample("out", key, msgtype, payload, sim_time_ns, time.time_ns()))

    def received(self, key: str, msgtype: str, payload: bytes, sim_time_ns: int) -> None:
        """Report an accepted incoming sample to the taps."""
        self._tap(WireSample("in", key, msgtype, payload, sim_time_ns, time.time_ns()))

    def _tap(self, sample: WireSample) -> None:
        if not self.taps:
            return
        with self._lock:
            for tap in list(self.taps):
                try:
                    tap(sample)
                except Exception as e:
                    log.error("wire tap %r failed and is removed: %s", tap, e)
                    self.taps.remove(tap)

    def close(self) -> None:
        self.graph.close()
        undeclare(*(pub for pub, _ in self._publishers.values()))
        self._publishers.clear()
