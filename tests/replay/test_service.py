"""The replay service over real zenoh on loopback: inserts, acks, samples, stats, bad input, stop, restart."""

from __future__ import annotations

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

from common.config import Config, ReplayConfig, ZenohConfig
from common.keys import Keys
from common.transport import close_session, free_loopback_endpoint, open_session
from common.wire import Ack, Batch, Batches, Chunk, Control, ReplayStats, SampleRequest, decode, encode
from replay.service import obs_size_for, serve
from tests.replay.test_buffer import check_batch as check_id_batch
from tests.replay.test_buffer import make_chunk as id_chunk

RUN = "replaytest"
REPO = Path(__file__).resolve().parents[2]
OBS = obs_size_for(Config())
# test_buffer's chunks carry ids in their values; mapped by x -> ID_OFFSET + ID_SCALE x (exact in float32) they
# lie in every input's range, rewards negated into a shaping step's, and with a discount of gamma^2 the service
# believes them (common.wire.Plausibility)
ID_OFFSET, ID_SCALE = 0.125, 2.0**-13
DISCOUNT = np.float32(Config().learner.discount ** 2)


def make_chunk(actor: str, seq: int, k: int = 16, d: int = OBS) -> Chunk:
    """test_buffer's chunk of k transitions, its values mapped into what a run can produce."""
    c = id_chunk(actor, seq, k=k, d=d)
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


def service_config(endpoint: str, storage: Path, **replay) -> Config:
    config = Config()
    replay_cfg = ReplayConfig(capacity=2000, min_size=64, samples_per_insert=4.0, samples_per_insert_tolerance=200,
                              storage_dir=str(storage), stats_period_s=0.2, max_actors=16, **replay)
    return dataclasses.replace(config, replay=replay_cfg,
                               zenoh=dataclasses.replace(config.zenoh, listen=[endpoint], run_id=RUN))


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
        if any(r.ok is not None for r in session.liveliness().get(keys.alive("replay", "0"), timeout=1.0)):
            return
        time.sleep(0.05)
    raise AssertionError("the replay service did not come up")


def wait_for_replay_gone(session: zenoh.Session, keys: Keys, deadline_s: float = 20.0) -> None:
    """Poll until the liveliness token of a stopped service has vanished from this session's view: a
    token seen before the session noticed the old process's end would pass `wait_for_replay` at once."""
    deadline = time.monotonic() + deadline_s
    while time.monotonic() < deadline:
        if not any(r.ok is not None for r in session.liveliness().get(keys.alive("replay", "0"), timeout=1.0)):
            return
        time.sleep(0.05)
    raise AssertionError("the stopped replay service's liveliness token did not go away")


def insert(session, keys, chunk: Chunk) -> Ack:
    raw = query(session, keys.replay_insert, encode(chunk, RUN))
    assert raw is not None, "no ack"
    return decode(raw, Ack, RUN)


@pytest.fixture
def service(tmp_path):
    """An in-process replay service (its own session) and a client session connected to it."""
    endpoint = free_loopback_endpoint()
    config = service_config(endpoint, tmp_path / "replay")
    stop, ready = threading.Event(), threading.Event()
    result: dict = {}
    thread = threading.Thread(target=lambda: result.update(serve(config, config.replay.storage_dir, stop,
                                                                 ready=ready)), daemon=True)
    thread.start()
    assert ready.wait(20)
    client = open_session(ZenohConfig(), connect=[endpoint])
    keys = Keys(config.zenoh.namespace, RUN)
    try:
        wait_for_replay(client, keys)
        yield client, keys, thread, result
    finally:
        close_session(client)
        stop.set()
        thread.join(20)
        assert not thread.is_alive()


def test_insert_sample_and_stats(service):
    client, keys, _, _ = service
    stats_sub = client.declare_subscriber(keys.replay_stats, zenoh.handlers.RingChannel(16))
    for seq in range(2):
        assert insert(client, keys, make_chunk("a0", seq, k=16, d=OBS)) == Ack("a0", seq, "stored")
    request = encode(SampleRequest(batch_size=32, num_batches=4, request_id=7), RUN)
    reply = decode(query(client, keys.replay_sample, request), Batches, RUN, obs_size=OBS)
    assert reply.status == "wait" and reply.request_id == 7 and "64" in reply.reason and not reply.batches
    for seq in range(2, 10):
        assert insert(client, keys, make_chunk("a0", seq, k=16, d=OBS)).status == "stored"
    assert insert(client, keys, make_chunk("a0", 3, k=16, d=OBS)) == Ack("a0", 3, "duplicate")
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


def _bad_chunk_payloads() -> dict[str, bytes | None]:
    good = make_chunk("a0", 0, k=8, d=OBS)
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
        "wrong obs size": encode(make_chunk("a0", 0, k=8, d=OBS + 4), RUN),
        "nan": encode(dataclasses.replace(good, obs=nan_obs), RUN),
        "wrong dtype": msgpack.packb({**body, "obs": {**body["obs"], "dtype": "float64"}}),
        "index out of range": encode(dataclasses.replace(good, next_obs_index=np.full(8, 99, np.int32)), RUN),
        "oversize": encode(make_chunk("a0", 0, k=2001, d=OBS), RUN),  # more than the buffer holds
    }


def test_bad_payloads_are_rejected_and_the_service_keeps_running(service):
    client, keys, _, _ = service
    bad = _bad_chunk_payloads()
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
        assert insert(client, keys, make_chunk("a0", seq, k=16, d=OBS)).status == "stored"
    reply = decode(query(client, keys.replay_sample, encode(SampleRequest(16, 2, 2), RUN)), Batches, RUN)
    assert reply.status == "ok"
    for batch in reply.batches:
        check_batch(batch, set(range(5)))


def test_control_stop_ends_the_service(service):
    client, keys, thread, result = service
    assert insert(client, keys, make_chunk("a0", 0, k=16, d=OBS)).status == "stored"
    client.put(keys.control, encode(Control("stop"), RUN))
    thread.join(20)
    assert not thread.is_alive()
    assert result["inserted_chunks"] == 1


def _start_replay_process(endpoint: str, run_dir: Path) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "replay", "--run-id", RUN, "--run-dir", str(run_dir), "--listen", endpoint,
           "--set", "replay.capacity=5000", "--set", "replay.min_size=1", "--log-period", "1"]
    return subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})


def test_process_killed_with_sigkill_reopens_its_storage(tmp_path):
    """`python -m replay` SIGKILLed mid-run, restarted on the same run dir: every acked chunk there once."""
    endpoint = free_loopback_endpoint()
    keys = Keys("arenaz", RUN)
    client = open_session(ZenohConfig(), connect=[endpoint])
    proc = _start_replay_process(endpoint, tmp_path)
    acked: list[tuple[str, int]] = []
    try:
        wait_for_replay(client, keys)
        for seq in range(40):
            ack = insert(client, keys, make_chunk(f"a{seq % 2}", seq // 2, k=16, d=OBS))
            assert ack.status == "stored"
            acked.append((ack.actor, ack.seq))
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        wait_for_replay_gone(client, keys)
        proc = _start_replay_process(endpoint, tmp_path)
        wait_for_replay(client, keys)
        # resends of everything acknowledged are duplicates; new chunks are stored
        for actor, seq in acked:
            assert insert(client, keys, make_chunk(actor, seq, k=16, d=OBS)).status == "duplicate"
        assert insert(client, keys, make_chunk("a0", 20, k=16, d=OBS)).status == "stored"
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
        close_session(client)
