"""Plausible, not only well-formed: what a run's actors really produce passes, anything else is refused.

The ranges are `common.wire.Plausibility`'s (declared with the messages); the last test is the issue's
attack 1 (chunks with rewards and observations of 1e30) against a real `python -m replay` process.
"""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from actors.actor import build_loop
from common.arena.observation import layout_for
from common.config import Config
from common.keys import Keys
from common.transport import close_session, open_run_session
from common.wire import Ack, Batch, Batches, Chunk, Plausibility, ReplayStats, SampleRequest, WireError, decode, encode
from tests.faults.harness import announce_actor
from tests.helpers import wait_for
from tests.run_network import run_hub

RUN = "plausible-test"
REPO = Path(__file__).resolve().parents[2]


def config_for(stage: str, **arena) -> Config:
    config = Config()
    config.arena = dataclasses.replace(config.arena, stage=stage, **arena)
    config.actor = dataclasses.replace(config.actor, num_envs=8, chunk_size=16, n_step=3)
    return config.validate()


def real_chunks(config: Config, steps: int, seed: int = 0) -> list[Chunk]:
    """The chunks an actor of `config` sends in `steps` vector steps (random actions: epsilon 1)."""
    loop = build_loop(config, "actor-0", seed)
    chunks = []
    for _ in range(steps):
        chunks += [chunk for _, chunk in loop.step()[0]]
    return [dataclasses.replace(c, actor="actor-0", seq=i, incarnation="1f2e") for i, c in enumerate(chunks)]


def refusal(chunk: Chunk, plausible: Plausibility) -> str | None:
    """The reason `decode` refuses `chunk` with, or None if it is believed."""
    try:
        decode(encode(chunk, RUN), Chunk, RUN, obs_size=chunk.obs.shape[1], plausible=plausible)
    except WireError as e:
        return e.reason
    return None


@pytest.mark.parametrize("stage, arena", [("static", {}), ("dynamic", {"noise": "high"}),
                                          ("semantic", {"noise": "high", "detection_noise": 0.2})])
def test_what_real_actors_send_is_plausible(stage, arena):
    """Random play (collisions, goals, timeouts, violations) on every stage, the safety phase's rewards
    on `semantic` (the run's harshest table): every chunk is believed."""
    config = config_for(stage, **arena)
    if stage == "semantic":
        config.rewards = dataclasses.replace(config.rewards, **config.schedule.safety_rewards())
    chunks = real_chunks(config, 160)
    assert len(chunks) >= 40
    plausible = Plausibility.for_config(config)
    assert [refusal(c, plausible) for c in chunks] == [None] * len(chunks)
    discounts = np.concatenate([c.discount for c in chunks])
    assert (discounts == 0).any() and (discounts > 0).any()  # terminal and bootstrapped transitions both met


def _set(array: np.ndarray, index, value: float) -> np.ndarray:
    out = np.array(array, copy=True)
    out[index] = value
    return out


def _transitions(chunk: Chunk, *rows: tuple[float, float]) -> dict:
    """Fields that give the chunk's first transitions these (reward, discount) pairs."""
    reward, discount = np.array(chunk.reward, copy=True), np.array(chunk.discount, copy=True)
    for i, (r, d) in enumerate(rows):
        reward[i], discount[i] = r, d
    return dict(reward=reward, discount=discount)


def test_each_impossible_value_is_refused_as_implausible():
    config = config_for("semantic")
    layout = layout_for("semantic", config.arena.num_beams)
    chunk = real_chunks(config, 40)[0]
    plausible = Plausibility.for_config(config)
    assert refusal(chunk, plausible) is None
    beam, goal, human = layout.ranges.start, layout.goal.start, layout.human.start
    gamma, n = config.learner.discount, config.actor.n_step
    diagonal = math.sqrt(2) * config.arena.size
    r, sc = config.rewards, config.schedule

    def steps(k: int) -> float:
        return sum(gamma**j for j in range(k))

    # by hand, from the reward table: the harshest step is the safety phase's, penalties in full
    penalties = sc.safety_human_violation + r.robot_violation + sc.safety_human_linger
    shaping = (r.away + penalties, r.towards)  # a step that does not end the episode
    ending = (r.collision + penalties, r.goal)  # the step that ends it
    bootstrapped = (shaping[0] * steps(n), shaping[1] * steps(n))  # discount gamma^n
    terminal_low = min(shaping[0] * steps(k - 1) + gamma ** (k - 1) * ending[0] for k in range(1, n + 1))
    cases = {
        "observation of 1e30": dict(obs=np.full_like(chunk.obs, 1e30)),
        "laser beyond range_max": dict(obs=_set(chunk.obs, (0, beam + 5), config.arena.range_max * 1.01)),
        "negative laser": dict(obs=_set(chunk.obs, (1, beam), -0.5)),
        "goal beyond the arena's diagonal": dict(obs=_set(chunk.obs, (0, goal), diagonal * 1.01)),
        "goal angle above pi": dict(obs=_set(chunk.obs, (0, goal + 1), 3.2)),
        "human clearance below minus both radii": dict(obs=_set(chunk.obs, (0, human), -1.0)),
        "human angle below -pi": dict(obs=_set(chunk.obs, (0, human + 1), -3.2)),
        "reward of 1e30": dict(reward=np.full_like(chunk.reward, 1e30)),
        "a goal inside a bootstrapped transition": _transitions(chunk, (r.goal, gamma**n)),
        "bootstrapped below n harshest steps": _transitions(chunk, (bootstrapped[0] * 1.01, gamma**n)),
        "terminal below the harshest ending": _transitions(chunk, (terminal_low * 1.01, 0.0)),
        "terminal above a goal": _transitions(chunk, (r.goal * 1.01, 0.0)),
        "discount not a power of gamma": dict(discount=_set(chunk.discount, 0, 0.5)),
        "discount gamma^(n+1)": dict(discount=_set(chunk.discount, 0, gamma ** (n + 1))),
    }
    reasons = {name: refusal(dataclasses.replace(chunk, **fields), plausible) for name, fields in cases.items()}
    assert reasons == dict.fromkeys(cases, "implausible")
    edges = dict(**_transitions(chunk, (terminal_low, 0.0), (r.goal, 0.0), bootstrapped, (bootstrapped[1], gamma**n),
                                (shaping[0], gamma)),
                 obs=_set(_set(chunk.obs, (0, goal), diagonal), (0, goal + 1), np.float32(np.pi)))
    edges["discount"][2] = gamma**n
    assert refusal(dataclasses.replace(chunk, **edges), plausible) is None  # the extremes themselves are believed
    assert refusal(dataclasses.replace(chunk, obs=np.full_like(chunk.obs, 1e30)), None) is None  # only well-formed


def test_batches_name_the_same_ranges():
    config = config_for("static")
    chunk = real_chunks(config, 40)[0]
    batch = Batch(obs=chunk.obs[chunk.obs_index], action=chunk.action, reward=chunk.reward, discount=chunk.discount,
                  next_obs=chunk.obs[chunk.next_obs_index], index=np.arange(len(chunk.action), dtype=np.int64),
                  weight=np.ones(len(chunk.action), np.float32))
    plausible = Plausibility.for_config(config)
    good = Batches(1, "ok", [batch])
    assert decode(encode(good, RUN), Batches, RUN, plausible=plausible).batches[0].reward.tolist() == \
        chunk.reward.tolist()
    bad = Batches(1, "ok", [batch, dataclasses.replace(batch, next_obs=np.full_like(batch.next_obs, -1e30))])
    with pytest.raises(WireError) as e:
        decode(encode(bad, RUN), Batches, RUN, plausible=plausible)
    assert e.value.reason == "implausible" and "next_obs" in str(e.value)


def _query(session: zenoh.Session, key: str, payload: bytes) -> bytes | None:
    for reply in session.get(key, payload=payload, timeout=5.0):
        if reply.ok is not None:
            return reply.ok.payload.to_bytes()
    return None


def test_attack_1_absurd_chunks_are_refused_by_the_real_replay_service(tmp_path):
    """The issue's attack 1: a stranger puts chunks of rewards 1e30 and observations 1e30 (finite, well
    formed) on replay/insert. The replay refuses every one ("implausible", counted in its stats) and
    stores the real chunks beside them; what it samples is what the actors sent."""
    config = Config()
    good = real_chunks(dataclasses.replace(config, actor=dataclasses.replace(config.actor, num_envs=4)), 70)[:6]
    forged = [dataclasses.replace(good[0], actor="stranger", seq=i, reward=np.full_like(good[0].reward, 1e30))
              for i in range(3)]
    forged += [dataclasses.replace(good[0], actor="stranger", seq=3 + i, obs=np.full_like(good[0].obs, 1e30))
               for i in range(3)]
    keys = Keys(config.zenoh.namespace, RUN)
    with run_hub(tmp_path, RUN) as hub:
        cmd = [sys.executable, "-m", "replay", "--run-id", RUN, "--run-dir", str(tmp_path), "--connect", hub.endpoint,
               "--credentials", hub.credentials, "--set", "replay.capacity=5000", "--set", "replay.min_size=1",
               "--log-period", "1"]
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})
        # a stranger without the credentials cannot connect at all: the forger is a peer holding the actor
        # password, sending the forged chunks beside a real actor's, under its own announced incarnation
        client = open_run_session(hub.zenoh, "actor")
        try:
            _attack_1(hub.session, client, keys, config, forged, good)
        finally:
            close_session(client)
            proc.terminate()
            assert proc.wait(20) == 0, proc.stderr.read()[-2000:]


def _insert_until_answered(client: zenoh.Session, keys: Keys, chunk: Chunk, timeout_s: float = 20.0) -> bytes:
    deadline = time.monotonic() + timeout_s
    while (raw := _query(client, keys.replay_insert, encode(chunk, RUN))) is None:
        assert time.monotonic() < deadline, "no ack"
        time.sleep(0.05)  # a sender's resend backoff
    return raw


def _attack_1(learner: zenoh.Session, client: zenoh.Session, keys: Keys, config: Config, forged: list[Chunk],
              good: list[Chunk]) -> None:
    token = announce_actor(client, keys, "actor-0")
    incarnation = str(client.zid())
    forged = [dataclasses.replace(c, incarnation=incarnation) for c in forged]
    good = [dataclasses.replace(c, incarnation=incarnation) for c in good]
    try:
        stats_sub = learner.declare_subscriber(keys.replay_stats, zenoh.handlers.RingChannel(4))
        replay_up = lambda: any(r.ok is not None for r in client.liveliness().get(keys.alive_of("replay", "0"),  # noqa: E731
                                                                                    timeout=1.0))
        assert wait_for(replay_up, 30), "the replay service did not come up"
        acks = [decode(_query(client, keys.replay_insert, encode(c, RUN)), Ack, RUN) for c in forged]
        for c in good:  # an error reply until the replay has seen the actor's token: retried as a sender does
            acks.append(decode(_insert_until_answered(client, keys, c), Ack, RUN))
        refused = [a for a in acks[: len(forged)] if a.status == "rejected" and a.reason.startswith("implausible")]
        stored = [a for a in acks[len(forged):] if a.status == "stored"]
        assert len(refused) == len(forged) and len(stored) == len(good), acks
        stats: list[ReplayStats] = []

        def rejected_six() -> bool:
            sample = stats_sub.try_recv()
            if sample is not None:
                stats.append(decode(sample.payload.to_bytes(), ReplayStats, RUN))
            return bool(stats) and stats[-1].rejected == len(forged)

        assert wait_for(rejected_six, 10), stats[-1:]
        reply = decode(_query(learner, keys.replay_sample, encode(SampleRequest(64, 4, 1), RUN)), Batches, RUN)
        assert reply.status == "ok"
        sampled_rewards = np.concatenate([b.reward for b in reply.batches])
        assert np.abs(sampled_rewards).max() <= config.rewards.goal * config.actor.n_step
        assert max(np.abs(b.obs).max() for b in reply.batches) <= math.sqrt(2) * config.arena.size
        assert stats[-1].size == sum(c.obs_index.shape[0] for c in good)
        print(f"\nattack 1: sent {len(forged)} absurd chunks (rewards / observations 1e30): refused "
              f"{len(refused)} (implausible), accepted 0; {len(stored)} real chunks stored beside them")
    finally:
        token.undeclare()
