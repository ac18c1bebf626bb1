"""Initial priorities (Ape-X): the chunk's |TD| under the actor's network, on a hand-set network, and a
real `python -m actors` sending them with `replay.prioritized` and none without."""

from __future__ import annotations

import signal

import numpy as np
import torch

from actors.priority import td_priorities
from common.arena.observation import layout_for
from common.config import NetworkConfig
from common.keys import Keys
from common.policy import Policy
from common.wire import MAX_PRIORITY, Chunk
from tests.actors.test_actor import RUN, ReplayAndLearnerStandIn, finish, start_actor  # noqa: F401 (RUN: the hub's)
from tests.helpers import wait_for

LAYOUT = layout_for("static")


def constant_q_policy(values) -> Policy:
    """A policy whose network says Q(s, a) = values[a] for every s (all weights 0, the last bias `values`)."""
    policy = Policy(LAYOUT, NetworkConfig(hidden=[8]))
    with torch.no_grad():
        for p in policy.net.parameters():
            p.zero_()
        policy.net.layers[-1].bias.copy_(torch.tensor(values, dtype=torch.float32))
    return policy


def chunk(action, reward, discount) -> Chunk:
    k = len(action)
    return Chunk(actor="", seq=0, weights_version=-1, obs=np.zeros((k + 1, LAYOUT.size), np.float32),
                 obs_index=np.arange(k, dtype=np.int32), next_obs_index=np.arange(1, k + 1, dtype=np.int32),
                 action=np.array(action, np.int64), reward=np.array(reward, np.float32),
                 discount=np.array(discount, np.float32))


def test_priorities_are_the_n_step_td_errors_of_the_actors_network():
    policy = constant_q_policy([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0])  # max_a Q = 6
    c = chunk(action=[0, 3, 6], reward=[1.0, -2.0, 0.5], discount=[0.9801, 0.0, 0.99])
    # |r + discount * 6 - Q(s, a)|: |1 + 5.8806 - 0|, |-2 + 0 - 3|, |0.5 + 5.94 - 6|
    np.testing.assert_allclose(td_priorities(policy, c), [6.8806, 5.0, 0.44], rtol=1e-5)
    assert td_priorities(policy, c).dtype == np.float32


def test_priorities_of_a_diverging_network_are_clipped_not_refused():
    policy = constant_q_policy([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 3e38])
    c = chunk(action=[0, 6], reward=[0.0, 0.0], discount=[0.99, 0.0])
    td = td_priorities(policy, c)
    assert td.tolist() == [MAX_PRIORITY, MAX_PRIORITY]


def test_actor_process_sends_priorities_only_when_the_replay_is_prioritized(hub):
    keys = Keys("arenaz", RUN)
    for prioritized in (True, False):
        services = ReplayAndLearnerStandIn(hub.session, keys, LAYOUT.size)
        proc = start_actor(hub, "--set", f"replay.prioritized={str(prioritized).lower()}")
        try:
            assert wait_for(lambda s=services: len(s.chunks) >= 3, 60), "no chunks from the actor"
            proc.send_signal(signal.SIGTERM)
            rc, out = finish(proc)
            assert rc == 0, out[-3000:]
            assert services.bad_chunks == 0
            for c in services.chunks:
                # one per transition (chunks flushed at exit are short), or none
                assert c.priority.shape == ((len(c.action),) if prioritized else (0,))
                assert np.isfinite(c.priority).all() and (c.priority >= 0).all()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
            services.close()
