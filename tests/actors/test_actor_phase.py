"""An actor switches phase over the wire: new stage, rewards and seed, same process, session and counters."""

from __future__ import annotations

import threading

import pytest

from actors.actor import ActorShell, env_seed
from common import wire
from common.config import Config
from common.keys import Keys
from common.transport import close_session, open_run_session
from tests.actors.test_actor import RUN, ReplayAndLearnerStandIn
from tests.helpers import wait_for

SEED = 5  # the run's seed (learner.seed)
ACTOR_INDEX = 1


def _config(hub) -> Config:
    config = Config()
    config.zenoh = hub.zenoh
    config.learner.seed = SEED
    config.arena.stage = "static"
    config.arena.semantic_observation = True  # one layout for every stage, as a curriculum has
    config.arena.timeout_s = 2.0
    config.actor.num_envs = 2
    config.actor.chunk_size = 16
    config.network.hidden = [16, 16]
    return config


def _supervised_seed(run_seed: int, stage_index: int, restarts: int = 0) -> int:
    """The seed the learner's supervisor gave an actor it restarted for curriculum stage `stage_index`."""
    return run_seed + 17 * stage_index + 1000 * ACTOR_INDEX + 100_000 * restarts


@pytest.fixture
def actor(hub):
    server = hub.session
    config = _config(hub)
    keys = Keys(config.zenoh.namespace, RUN)
    services = ReplayAndLearnerStandIn(server, keys, 366)
    session = open_run_session(config.zenoh, "actor")
    stop = threading.Event()
    shell = ActorShell(config, session, keys, "actor-1", ACTOR_INDEX, 2, _supervised_seed(SEED, 0), stop)
    thread = threading.Thread(target=shell.run, args=(0,), daemon=True)
    thread.start()
    try:
        yield shell, server, keys, services
    finally:
        stop.set()
        thread.join(20)
        shell.close()
        close_session(session)
        services.close()


def test_a_phase_message_switches_the_actor_without_a_restart(actor):
    shell, server, keys, services = actor
    session, sender, policy = shell.session, shell.sender, shell.loop.policy
    assert shell.loop.phase == -1 and shell.loop.env.config.arena.stage == "static"
    assert wait_for(lambda: services.episodes and shell.loop.env_steps > 100, 60)
    steps_before = shell.loop.env_steps

    server.put(keys.phase, b"not a phase")  # dropped and counted, never fatal
    server.put(keys.phase, wire.encode(wire.Phase(1, "lava", {}, SEED), RUN))
    server.put(keys.phase, wire.encode(wire.Phase(1, "semantic", {"human_violation": -37.5, "human_linger": -1.5},
                                                  SEED + 17 * 2), RUN))
    assert wait_for(lambda: shell.loop.phase == 1, 30)
    env = shell.loop.env
    assert env.config.arena.stage == "semantic"
    assert env.config.rewards.human_violation == -37.5 and env.config.rewards.human_linger == -1.5
    assert env.config.rewards.goal == Config().rewards.goal  # what the phase does not override stays
    assert env.seed == env_seed(_supervised_seed(SEED, 2), ACTOR_INDEX)  # as the old restart seeded it
    assert shell.phases.rejected_total == 2
    # the same process state: session, sender, network, and counters that keep counting
    assert shell.session is session and shell.sender is sender and shell.loop.policy is policy
    assert shell.loop.env_steps >= steps_before
    assert wait_for(lambda: any(e.phase == 1 for e in services.episodes), 60)
    assert all(e.stage == ("semantic" if e.phase == 1 else "static") for e in services.episodes)
    first_new = next(i for i, e in enumerate(services.episodes) if e.phase == 1)
    assert all(e.phase == 1 for e in services.episodes[first_new:])  # the old phase's results came first

    server.put(keys.phase, wire.encode(wire.Phase(1, "dynamic", {}, 0), RUN))  # the same index: nothing to do
    assert not wait_for(lambda: shell.loop.env.config.arena.stage != "semantic", 1.0)
    assert services.bad_chunks == 0


def test_a_late_actor_asks_for_the_current_phase(hub):
    server = hub.session
    config = _config(hub)
    keys = Keys(config.zenoh.namespace, RUN)
    current = wire.encode(wire.Phase(3, "dynamic", {"goal": 50.0}, SEED + 17), RUN)
    queryable = server.declare_queryable(keys.phase)

    def serve():
        try:
            for query in queryable:
                with query:
                    query.reply(keys.phase, current)
        except Exception:
            pass

    threading.Thread(target=serve, daemon=True).start()
    session = open_run_session(config.zenoh, "actor")
    shell = None
    try:
        shell = ActorShell(config, session, keys, "actor-1", ACTOR_INDEX, 2, _supervised_seed(SEED, 0, restarts=1),
                           threading.Event())
        env = shell.loop.env
        assert shell.loop.phase == 3 and env.config.arena.stage == "dynamic" and env.config.rewards.goal == 50.0
        assert env.seed == env_seed(_supervised_seed(SEED, 1, restarts=1), ACTOR_INDEX)
        assert shell.loop.phase == 3
    finally:
        if shell is not None:
            shell.close()
        queryable.undeclare()
        close_session(session)
