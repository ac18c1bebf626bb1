"""Weights versions advance by plausible steps: the issue's attack 2 (a version of 2^62 of the right
shape) is not adopted and real updates keep coming; a new learner incarnation may restart the versions.

Real zenoh sessions on loopback; the learner side is the real `WeightsBroadcaster` (which holds the
learner's liveliness token), the stranger a plain session putting on the weights key. The sessions
form a plain peer mesh (a run with `zenoh.auth = false`), where anyone may put weights: the version
check is what stands then, and what stands behind the access control of a run with logins.
"""

from __future__ import annotations

import time

import pytest

from actors.weights import VERSION_SLACK, WeightsFollower, max_versions_per_s
from common import wire
from common.arena.observation import layout_for
from common.config import Config, NetworkConfig, ZenohConfig
from common.keys import Keys
from common.network import state_to_arrays
from common.policy import Policy
from common.transport import close_session, free_loopback_endpoint, open_session
from learner.broadcast import WeightsBroadcaster
from tests.helpers import wait_for

RUN = "weightstest"
HIDDEN = [16, 16]
LAYOUT = layout_for("static")
KEYS = Keys("arenaz", RUN)


def forged_weights(version: int) -> bytes:
    """Weights of the right layout, widths and shapes: only the version gives them away."""
    net = Policy(LAYOUT, NetworkConfig(hidden=HIDDEN)).net
    return wire.encode(wire.Weights(version, 0.1, 0, LAYOUT.name, HIDDEN, state_to_arrays(net)), RUN)


class Actor:
    """A follower as an actor holds it (its own session), and the versions it adopted."""

    def __init__(self, endpoint: str, versions_per_s: float):
        self.session = open_session(ZenohConfig(), connect=[endpoint])
        shapes = {k: tuple(v.shape) for k, v in Policy(LAYOUT, NetworkConfig(hidden=HIDDEN)).net.state_dict().items()}
        self.follower = WeightsFollower(self.session, KEYS, RUN, LAYOUT, expected_shapes=shapes, hidden=HIDDEN,
                                        query_latest=False, versions_per_s=versions_per_s)
        self.adopted: list[int] = []

    def adopts(self, version: int) -> bool:
        w = self.follower.poll()
        if w is not None:
            self.adopted.append(w.version)
        return version in self.adopted

    def close(self) -> None:
        self.follower.close()
        close_session(self.session)


class Learner:
    """A learner's weights broadcast on its own session (its first publish declares its token)."""

    def __init__(self, endpoint: str):
        self.session = open_session(ZenohConfig(), connect=[endpoint])
        self.net = Policy(LAYOUT, NetworkConfig(hidden=HIDDEN)).net
        self.broadcaster = WeightsBroadcaster(self.session, KEYS, RUN, LAYOUT.name, HIDDEN)

    def publish(self, version: int) -> None:
        self.broadcaster.publish(self.net, version, 0.1, 0)

    def publish_until_adopted(self, actor: Actor, version: int, timeout: float = 10.0) -> bool:
        """Publish `version` again until `actor` adopted it: a put made before the actor's subscription
        reached this session is lost, and a repeat of an adopted version is only stale."""
        def adopted() -> bool:
            self.publish(version)
            return actor.adopts(version)
        return wait_for(adopted, timeout)

    def close(self) -> None:
        self.broadcaster.close()
        close_session(self.session)


@pytest.fixture
def hub():
    """A plain peer mesh: (endpoint, the stranger's session listening on it)."""
    endpoint = free_loopback_endpoint()
    session = open_session(ZenohConfig(), listen=[endpoint])
    try:
        yield endpoint, session
    finally:
        close_session(session)


@pytest.fixture
def actor(hub):
    endpoint, _ = hub
    a = Actor(endpoint, max_versions_per_s(Config()))
    try:
        yield a
    finally:
        a.close()


def test_attack_2_a_huge_version_is_not_adopted_and_real_updates_go_on(hub, actor):
    endpoint, stranger = hub
    learner = Learner(endpoint)
    try:
        assert learner.publish_until_adopted(actor, 0), actor.adopted
        for version in (1, 2):
            learner.publish(version)
            assert wait_for(lambda v=version: actor.adopts(v), 10), actor.adopted
        forged = [2**62, 2**62 + 1, 10**9, 2 + VERSION_SLACK + 1000]
        for i, version in enumerate(forged):
            stranger.put(KEYS.weights, forged_weights(version))
            assert wait_for(lambda i=i: actor.follower.rejected["version_jump"] == i + 1, 10)
        for version in range(3, 8):
            learner.publish(version)
            assert wait_for(lambda v=version: actor.adopts(v), 10), actor.adopted
        assert actor.adopted == list(range(8))
        print(f"\nattack 2: sent {len(forged)} forged weights (versions up to 2^62+1, right shapes): refused "
              f"{actor.follower.rejected['version_jump']} (version_jump), adopted 0; real versions adopted "
              f"{len(actor.adopted)} of {len(actor.adopted)}")
    finally:
        learner.close()


def test_a_gap_allows_what_the_learner_can_have_published_in_it(hub):
    endpoint, _ = hub
    actor = Actor(endpoint, versions_per_s=100.0)
    learner = Learner(endpoint)
    try:
        assert learner.publish_until_adopted(actor, 0)
        started = time.monotonic()
        time.sleep(0.2)  # the learner goes on publishing meanwhile, the actor misses it (a partition)
        learner.publish(VERSION_SLACK + 10)  # 10 more than the slack: 0.1 s at 100 versions/s
        assert wait_for(lambda: actor.adopts(VERSION_SLACK + 10), 10), (actor.adopted, time.monotonic() - started)
    finally:
        learner.close()
        actor.close()


def test_a_new_learner_incarnation_may_restart_the_versions(hub, actor):
    """A resumed run restarts from its checkpoint's (older) version: the new token lets the actor follow;
    within one incarnation an older version stays stale."""
    endpoint, _ = hub
    first = Learner(endpoint)
    assert first.publish_until_adopted(actor, 0), actor.adopted
    for version in range(1, 6):
        first.publish(version)
    assert wait_for(lambda: actor.adopts(5), 10), actor.adopted
    first.publish(3)
    assert wait_for(lambda: actor.follower.stale >= 1, 10)
    first.close()
    second = Learner(endpoint)
    try:
        before = list(actor.adopted)  # [.., 5]: versions queued together arrive latest-only

        def adopted_again() -> bool:  # the new learner's version 3 (stale until its token is seen)
            second.publish(3)
            actor.adopts(3)
            return actor.adopted == before + [3]

        assert wait_for(adopted_again, 10), actor.adopted
        second.publish(4)
        assert wait_for(lambda: actor.adopts(4) and actor.adopted == before + [3, 4], 10), actor.adopted
    finally:
        second.close()
