"""The latest-value publisher: puts reach subscribers, and late joiners get the last one by asking."""

from __future__ import annotations

import time

from actors.phase import PhaseFollower
from common import wire
from common.config import ZenohConfig
from common.keys import Keys
from common.transport import close_session, free_loopback_endpoint, open_session
from learner.latest import LatestPublisher

RUN = "latest-test"


def _wait(cond, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not cond():
        time.sleep(0.02)
    return cond()


def test_a_late_actor_gets_the_current_phase_and_then_each_announcement():
    endpoint = free_loopback_endpoint()
    learner = open_session(ZenohConfig(), listen=[endpoint])
    actor = open_session(ZenohConfig(), connect=[endpoint])
    keys = Keys("arenaz", RUN)
    publisher = LatestPublisher(learner, keys.phase)
    follower = None
    try:
        assert list(actor.get(keys.phase, timeout=1.0)) == []  # nothing published yet: no answer
        publisher.publish(wire.encode(wire.Phase(0, "static", {}, 0), RUN))
        publisher.publish(wire.encode(wire.Phase(1, "dynamic", {"goal": 50.0}, 17), RUN))
        follower = PhaseFollower(actor, keys, RUN)  # starts late: asks
        first = []  # its answer may come a moment later
        assert _wait(lambda: first.append(follower.poll()) or any(p is not None for p in first))
        assert [p for p in first if p is not None] == [wire.Phase(1, "dynamic", {"goal": 50.0}, 17)]
        assert publisher.served == 1
        publisher.publish(wire.encode(wire.Phase(2, "semantic", {}, 34), RUN))
        got = []
        assert _wait(lambda: got.append(follower.poll()) or any(p is not None for p in got))
        assert [p.index for p in got if p is not None] == [2] and follower.rejected_total == 0
        learner.put(keys.phase, wire.encode(wire.Phase(3, "semantic", {}, 0), "another-run"))
        assert _wait(lambda: follower.rejected["run"] == 1)
        assert follower.poll() is None
    finally:
        if follower is not None:
            follower.close()
        publisher.close()
        close_session(actor)
        close_session(learner)
