"""The bridge's episodes on simulated time: the sensors' phase and the commands around a sim/reset.

An in-process `Bridge` on a real zenoh session, ticked by the test; its samples and queries go over
that session (zenoh delivers a session's own puts and queries to its own subscribers and queryables).
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import zenoh

from common.config import load_config
from common.transport import close_session, open_session
from deploy.bridge.clock import NS_PER_S
from deploy.bridge.latency import CONTROL_ATTACHMENT
from deploy.bridge.sim import Bridge
from deploy.ros import messages as ros
from tests.deploy.test_bridge_agent import empty_world


@pytest.fixture()
def bridge():
    config = load_config(overrides=["ros.use_sim_time=true", "bridge.marker_dropout=1.0"])  # every marker missed...
    session = open_session(config.zenoh)
    b = Bridge(config, session, np.random.default_rng(0))
    try:
        yield b
    finally:
        b.close()
        close_session(session)


def _received(sub, count: int) -> list[int]:
    """The stamps [ns] of `count` samples of a FifoChannel subscriber (within 10 s)."""
    stamps, deadline = [], time.monotonic() + 10.0
    while len(stamps) < count:
        assert time.monotonic() < deadline, f"{len(stamps)} of {count} samples"
        sample = sub.try_recv()
        if sample is None:
            time.sleep(0.002)
            continue
        stamps.append(_stamp(sample))
    return stamps


def _stamp(sample: zenoh.Sample) -> int:
    payload = sample.payload.to_bytes()
    try:
        return ros.decode_scan(payload).stamp_ns
    except ros.RosDecodeError:
        return ros.decode_point(payload).stamp_ns


def _reset(b: Bridge, scenario: dict) -> int:
    """sim/reset over the session, served by the next tick (no sooner: the request is held until then);
    returns the simulated time it was served at [ns]."""
    receiver = b.session.get(b.topics.sim_reset, payload=json.dumps({"scenario": scenario}), timeout=10.0)
    deadline = time.monotonic() + 10.0
    while b.queries.held != ("reset",):
        assert time.monotonic() < deadline, "sim/reset never reached the bridge"
        b.queries.serve_pending(lambda kind, payload: (False, {}), ())  # serves nothing: holds it
        time.sleep(0.002)
    episode = b.counters.episode
    b.tick()
    body = json.loads(receiver.recv().ok.payload.to_bytes())
    assert body["ok"] and b.counters.episode == episode + 1
    return body["time_ns"]


def test_the_sensors_count_from_the_episodes_first_instant_and_its_first_marker_is_never_missed(bridge):
    """Scans at 5 Hz and the camera at 10 Hz, the first of each at the episode's first control instant,
    wherever among the ticks its reset landed; the marker, missed in every other frame here, is seen in
    that first one."""
    b = bridge
    scans = b.session.declare_subscriber(b.topics.scan, zenoh.handlers.FifoChannel(100))
    goals = b.session.declare_subscriber(b.topics.goal, zenoh.handlers.FifoChannel(100))
    try:
        for _ in range(7):  # to t = 0.35 s: between two control instants
            b.tick()
        assert _reset(b, empty_world()) == round(0.35 * NS_PER_S)  # the tick to 0.40 s, its first instant
        while b.clock.now_ns < NS_PER_S:
            b.tick()
        scan_ms = [round(s / 1e6) for s in _received(scans, 6)]
        goal_ms = [round(s / 1e6) for s in _received(goals, 2)]
    finally:
        scans.undeclare()
        goals.undeclare()
    assert scan_ms == [100, 300, 400, 600, 800, 1000]
    assert goal_ms == [100, 400]
    assert b.counters.episode == 2


def _command(b: Bridge, control_s: float) -> None:
    """A cmd_vel stamped with the control instant it was computed for, as the agent and planners send."""
    control_ns = round(control_s * NS_PER_S)
    b.session.put(b.topics.cmd_vel, ros.encode_cmd_vel(0.2, 0.0, "TwistStamped", control_ns),
                  attachment=CONTROL_ATTACHMENT.pack(control_ns, control_ns))


def _tick_until(b: Bridge, done) -> None:
    deadline = time.monotonic() + 10.0
    while not done():
        assert time.monotonic() < deadline, "the command never reached the bridge"
        b.tick()


def test_a_command_computed_before_a_reset_is_dropped_and_a_later_one_drives(bridge):
    b = bridge
    for _ in range(4):
        b.tick()
    assert _reset(b, empty_world()) == round(0.2 * NS_PER_S)
    _command(b, 0.2)  # computed at the reset's instant: on the world before it
    _tick_until(b, lambda: b.counters.stale_commands == 1)
    assert b.counters.commands == 0 and b.drive.v == 0.0
    _command(b, 0.3)
    _tick_until(b, lambda: b.counters.commands == 1)
    assert b.counters.stale_commands == 1 and b.state(b.clock.now_ns)["stale_commands"] == 1
