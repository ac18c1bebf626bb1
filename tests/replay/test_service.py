"""The replay service over real zenoh on loopback: inserts, acks, samples, stats, bad input, stop, restart.

The client session announces its actors as an actor process does, with liveliness tokens
`alive/actor/<actor>/<zid>`; its chunks name that zid as their incarnation.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from actors.sender import ChunkSender
from common.config import Config, ReplayConfig, ZenohConfig
from common.holders import TokenHolders
from common.keys import Keys
from common.wire import Ack, Batch, Batches, Chunk, Control, ReplayStats, SampleRequest, decode, encode
from replay.service import obs_size_for, serve
from tests.helpers import wait_for, wait_idle
from tests.replay.test_buffer import INC
from tests.replay.test_buffer import check_batch as check_id_batch
from tests.replay.test_buffer import make_chunk as id_chunk
from tests.run_network import run_hub

RUN = "replaytest"
REPO = Path(__file__).resolve().parents[2]
OBS = obs_size_for(Config())
# test_buffer's chunks carry ids in their values; mapped by x -> ID_OFFSET + ID_SCALE x (exact in float32) they
# lie in every input's range, rewards negated into a shaping step's, and with a discount of gamma^2 the service
# believes them (common.wire.Plausibility)
ID_OFFSET, ID_SCALE = 0.125, 2.0**-13
DISCOUNT = np.float32(Config().learner.discount ** 2)


def make_chunk(actor: str, seq: int, k: int = 16, d: int = OBS, incarnation: str = INC) -> Chunk:
    """test_buffer's chunk of k transitions, its values mapped into what a run can produce."""
    c = id_chunk(actor, seq, k=k, d=d, incarnation=incarnation)
    return dataclasses.replace(c, obs=ID_OFFSET + ID_SCALE * c.obs, reward=-(ID_OFFSET + ID_SCALE * c.reward),
                               discount=np.full(k, DISCOUNT))


def check_batch(batch: Batch, live_seqs: set[int] | None = None) -> None:
    """test_buffer's checks on a batch of `make_chunk`'s transitions, mapped back to their ids."""
    assert (batch.discount == DISCOUNT).all()

    def ids(x: np.ndarray) -> np.ndarray:
        return (x - np.float32(ID_OFFSET)) / np.float32(ID_SCALE)

    check_id_batch(dataclasses.replace(batch, obs=ids(batch.obs), next_obs=ids(batch.next_obs),
                                       reward=ids(-batch.reward), discount=np.full_like(batch.discount, 0.98)),
                   live_seqs)


def service_config(zenoh_config: ZenohConfig, storage: Path, **replay) -> Config:
    """The replay's config in the run of `zenoh_config` (a `RunHub`'s client settings)."""
    config = Config()
    replay_cfg = ReplayConfig(capacity=2000, min_size=64, samples_per_insert=4.0, samples_per_insert_tolerance=200,
                              storage_dir=str(storage), stats_period_s=0.2, max_actors=16, **replay)
    return dataclasses.replace(config, replay=replay_cfg,
                               zenoh=dataclasses.replace(zenoh_config, run_id=RUN))


def query(session: zenoh.Session, key: str, payload: bytes | None, timeout: float = 5.0) -> bytes | None:
    kwargs = {} if payload is None else {"payload": payload}
    for reply in session.get(key, timeout=timeout, **kwargs):
        if reply.ok is not None:
            return reply.ok.payload.to_bytes()
    return None


def wait_for_replay(session: zenoh.Session, keys: Keys, deadline_s: float = 20.0) -> None:
    """Poll the liveliness token (declared after the queryables) until the service is up."""
    deadline = time.monotonic() + deadline_s
    while time.monotonic() < deadline:
        if any(r.ok is not None for r in session.liveliness().get(keys.alive_of("replay", "0"), timeout=1.0)):
            return
        time.sleep(0.05)
    raise AssertionError("the replay service did not come up")


def wait_for_replay_gone(session: zenoh.Session, keys: Keys, deadline_s: float = 20.0) -> None:
    """Poll until the liveliness token of a stopped service has vanished from this session's view: a
    token seen before the session noticed the old process's end would pass `wait_for_replay` at once."""
    deadline = time.monotonic() + deadline_s
    while time.monotonic() < deadline:
        if not any(r.ok is not None for r in session.liveliness().get(keys.alive_of("replay", "0"), timeout=1.0)):
            return
        time.sleep(0.05)
    raise AssertionError("the stopped replay service's liveliness token did not go away")


def announce(session: zenoh.Session, keys: Keys, *actors: str) -> tuple[str, list]:
    """Declare `session`'s liveliness tokens for `actors`; its incarnation (zid) and the tokens."""
    zid = str(session.zid())
    return zid, [session.liveliness().declare_token(keys.alive("actor", a, zid)) for a in actors]


def insert(session, keys, chunk: Chunk, deadline_s: float = 10.0) -> Ack:
    """Insert `chunk` and return its Ack; an error reply (the service has not seen the token yet) is
    retried until the deadline, as an actor's sender does."""
    deadline = time.monotonic() + deadline_s
    while True:
        raw = query(session, keys.replay_insert, encode(chunk, RUN))
        if raw is not None:
            return decode(raw, Ack, RUN)
        assert time.monotonic() < deadline, "no ack"
        time.sleep(0.05)


@pytest.fixture
def service(tmp_path):
    """An in-process replay service (its own session, a client of the run) and the run's router session
    (the learner's side, which also stands in for the actors)."""
    with run_hub(tmp_path, RUN) as hub, served(hub, service_config(hub.zenoh, tmp_path / "replay"), "a0",
                                                "a1") as (keys, thread, result, inc):
        yield hub.session, keys, thread, result, inc


@contextlib.contextmanager
def served(hub, config, *actors: str):
    """`serve(config)` on a thread, ready and found by the hub's session, with `actors` announced;
    yields (keys, the thread, serve()'s final counters once the block has left, the incarnation)."""
    stop, ready = threading.Event(), threading.Event()
    result: dict = {}
    thread = threading.Thread(target=lambda: result.update(serve(config, config.replay.storage_dir, stop,
                                                                 ready=ready)), daemon=True)
    thread.start()
    keys = Keys(config.zenoh.namespace, RUN)
    try:
        assert ready.wait(20)
        wait_for_replay(hub.session, keys)
        inc, _tokens = announce(hub.session, keys, *actors)
        yield keys, thread, result, inc
    finally:
        stop.set()
        thread.join(20)
        assert not thread.is_alive()


def test_insert_sample_and_stats(service):
    client, keys, _, _, inc = service
    stats_sub = client.declare_subscriber(keys.replay_stats, zenoh.handlers.RingChannel(16))
    for seq in range(2):
        assert insert(client, keys, make_chunk("a0", seq, k=16, d=OBS, incarnation=inc)) == Ack("a0", seq, "stored")
    request = encode(SampleRequest(batch_size=32, num_batches=4, request_id=7), RUN)
    reply = decode(query(client, keys.replay_sample, request), Batches, RUN, obs_size=OBS)
    assert reply.status == "wait" and reply.request_id == 7 and "64" in reply.reason and not reply.batches
    for seq in range(2, 10):
        assert insert(client, keys, make_chunk("a0", seq, k=16, d=OBS, incarnation=inc)).status == "stored"
    assert insert(client, keys, make_chunk("a0", 3, k=16, d=OBS, incarnation=inc)) == Ack("a0", 3, "duplicate")
    reply = decode(query(client, keys.replay_sample, request), Batches, RUN, obs_size=OBS)
    assert reply.status == "ok" and len(reply.batches) == 4
    for batch in reply.batches:
        assert batch.obs.shape == (32, OBS)
        check_batch(batch, set(range(10)))
    # limiter: 4 x 160 inserted + 200 = 840 allowed; 128 sampled so far, so 6 more requests fit, then "wait"
    statuses = [decode(query(client, keys.replay_sample, request), Batches, RUN, obs_size=OBS).status
                for _ in range(7)]
    assert statuses == ["ok"] * 5 + ["wait"] * 2
    deadline = time.monotonic() + 10
    latest = None
    while time.monotonic() < deadline:
        sample = stats_sub.try_recv()
        if sample is None:
            time.sleep(0.05)
            continue
        latest = decode(sample.payload.to_bytes(), ReplayStats, RUN)
        if latest.sampled == 768:
            break
    assert latest is not None
    assert (latest.size, latest.inserted, latest.sampled, latest.duplicates, latest.capacity) == (160, 160, 768, 1,
                                                                                                 2000)


def test_limit_inserts_holds_the_actors_while_they_run_ahead_of_the_learner(tmp_path):
    """replay.limit_inserts: a chunk is always stored, and its ack asks for a pause exactly while
    4 x inserted - sampled exceeds the tolerance of 200 (and the buffer holds min_size)."""
    with run_hub(tmp_path, RUN) as hub, served(hub, service_config(hub.zenoh, tmp_path / "replay", limit_inserts=True),
                                                "a0") as (keys, _, _, inc):
        client = hub.session
        stats_sub = client.declare_subscriber(keys.replay_stats, zenoh.handlers.RingChannel(16))

        def put(seq: int) -> Ack:
            ack = insert(client, keys, make_chunk("a0", seq, k=16, d=OBS, incarnation=inc))
            assert ack.status == "stored"
            return ack

        def take(batches: int) -> None:
            request = encode(SampleRequest(batch_size=32, num_batches=batches, request_id=1), RUN)
            assert decode(query(client, keys.replay_sample, request), Batches, RUN, obs_size=OBS).status == "ok"

        assert [put(seq).hold_s for seq in range(3)] == [0.0] * 3  # 48 < min_size 64: never held
        assert put(3).hold_s > 0  # 64 inserted, lead 256 > 200
        take(2)  # sampled 64
        assert put(4).hold_s > 0  # 80 inserted, lead 320 - 64 = 256
        take(4)  # sampled 192
        assert put(5).hold_s == 0.0  # 96 inserted, lead 384 - 192 = 192 <= 200
        latest = None
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and (latest is None or latest.inserted < 96):
            sample = stats_sub.try_recv()
            if sample is None:
                time.sleep(0.05)
                continue
            latest = decode(sample.payload.to_bytes(), ReplayStats, RUN)
        assert latest is not None and (latest.inserted, latest.sampled, latest.holds) == (96, 192, 2)


def test_chunks_sent_before_their_token_are_stored_once_it_arrives(service):
    """An unannounced chunk gets an error reply, not an Ack: the sender keeps it and resends it."""
    client, keys, _, _, _ = service
    holders = TokenHolders(client, keys, "replay", "0")
    sender = ChunkSender(client, keys.replay_insert, RUN, "late", ack_timeout_s=0.3, replay=holders)
    for seq in range(3):
        sender.submit(make_chunk("a0", seq, k=16, d=OBS), 0)  # the sender stamps actor, seq and incarnation
    assert wait_for(lambda: sender.counters().resent >= 6, 20), sender.counters()
    assert sender.counters().acked == 0 and sender.counters().rejected == 0
    token = client.liveliness().declare_token(keys.alive("actor", "late", str(client.zid())))
    assert wait_idle(sender, 20), sender.counters()
    counters = sender.counters()
    sender.close(0.0)
    holders.close()
    token.undeclare()
    assert (counters.acked, counters.duplicates, counters.rejected) == (3, 0, 0)


def _bad_chunk_payloads(inc: str) -> dict[str, bytes | None]:
    good = make_chunk("a0", 0, k=8, d=OBS, incarnation=inc)
    body = msgpack.unpackb(encode(good, RUN))
    rng = np.random.default_rng(3)
    nan_obs = np.array(good.obs)
    nan_obs[2, 5] = np.nan
    return {
        "random bytes": rng.bytes(300),
        "truncated": encode(good, RUN)[:-40],
        "empty": None,
        "other run": encode(good, "someone-else"),
        "old schema": msgpack.packb({**body, "v": 0}),
        "wrong kind": encode(Control("stop"), RUN),
        "wrong obs size": encode(make_chunk("a0", 0, k=8, d=OBS + 4, incarnation=inc), RUN),
        "nan": encode(dataclasses.replace(good, obs=nan_obs), RUN),
        "wrong dtype": msgpack.packb({**body, "obs": {**body["obs"], "dtype": "float64"}}),
        "index out of range": encode(dataclasses.replace(good, next_obs_index=np.full(8, 99, np.int32)), RUN),
        "oversize": encode(make_chunk("a0", 0, k=2001, d=OBS, incarnation=inc), RUN),  # more than the buffer holds
    }


def test_bad_payloads_are_rejected_and_the_service_keeps_running(service):
    client, keys, _, _, inc = service
    bad = _bad_chunk_payloads(inc)
    for name, payload in bad.items():
        raw = query(client, keys.replay_insert, payload)
        assert raw is not None, name
        ack = decode(raw, Ack, RUN)
        assert ack.status == "rejected", name
        if name in ("nan", "wrong dtype", "index out of range", "oversize", "other run"):
            assert (ack.actor, ack.seq) == ("a0", 0), name  # the sender can tell which chunk was refused
    for payload in (b"\x81\xa1v", encode(SampleRequest(0, 1, 1), RUN), None,
                    encode(SampleRequest(64, 4, 1), "someone-else")):
        reply = decode(query(client, keys.replay_sample, payload), Batches, RUN)
        assert reply.status == "wait" and reply.reason.startswith("rejected"), reply
    # garbage on the control key is ignored, not obeyed
    client.put(keys.control, b"\x00garbage")
    for seq in range(5):
        assert insert(client, keys, make_chunk("a0", seq, k=16, d=OBS, incarnation=inc)).status == "stored"
    reply = decode(query(client, keys.replay_sample, encode(SampleRequest(16, 2, 2), RUN)), Batches, RUN)
    assert reply.status == "ok"
    for batch in reply.batches:
        check_batch(batch, set(range(5)))


def test_control_stop_ends_the_service(service):
    client, keys, thread, result, inc = service
    assert insert(client, keys, make_chunk("a0", 0, k=16, d=OBS, incarnation=inc)).status == "stored"
    client.put(keys.control, encode(Control("stop"), RUN))
    thread.join(20)
    assert not thread.is_alive()
    assert result["inserted_chunks"] == 1


def start_replay_process(hub, run_dir: Path) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "replay", "--run-id", RUN, "--run-dir", str(run_dir), "--connect", hub.endpoint,
           "--credentials", hub.credentials,
           "--set", "replay.capacity=5000", "--set", "replay.min_size=1", "--log-period", "1"]
    return subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})


@pytest.fixture
def hub(tmp_path):
    """The run's router (the learner's side), which `python -m replay` logs in to."""
    with run_hub(tmp_path, RUN) as network:
        yield network


def test_process_killed_with_sigkill_reopens_its_storage(tmp_path, hub):
    """`python -m replay` SIGKILLed mid-run, restarted on the same run dir: every acked chunk there once."""
    keys = Keys("arenaz", RUN)
    client = hub.session
    proc = start_replay_process(hub, tmp_path)
    inc, _tokens = announce(client, keys, "a0", "a1")
    acked: list[tuple[str, int]] = []
    try:
        wait_for_replay(client, keys)
        for seq in range(40):
            ack = insert(client, keys, make_chunk(f"a{seq % 2}", seq // 2, k=16, d=OBS, incarnation=inc))
            assert ack.status == "stored"
            acked.append((ack.actor, ack.seq))
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        wait_for_replay_gone(client, keys)
        proc = start_replay_process(hub, tmp_path)
        wait_for_replay(client, keys)
        # resends of everything acknowledged are duplicates; new chunks are stored
        for actor, seq in acked:
            assert insert(client, keys, make_chunk(actor, seq, k=16, d=OBS, incarnation=inc)).status == "duplicate"
        assert insert(client, keys, make_chunk("a0", 20, k=16, d=OBS, incarnation=inc)).status == "stored"
        reply = decode(query(client, keys.replay_sample, encode(SampleRequest(64, 2, 1), RUN)), Batches, RUN)
        assert reply.status == "ok"
        for batch in reply.batches:
            check_batch(batch, set(range(21)))
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0
        log = proc.stderr.read()
        assert "stopped with 656 transitions (41 chunks stored, 40 duplicates" in log, log[-2000:]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
