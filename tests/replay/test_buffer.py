"""ReplayBuffer: sampling correctness, FIFO eviction, dedup, sentinels, reopening and crash safety.

Every test chunk comes from incarnation INC of its actor, announced first as the replay service
does when it sees the actor's liveliness token.

Test chunks carry their own ground truth: every observation row holds its id (seq * 1000 + row) in
all columns, `reward` is the id of the transition's observation and `action` the id distance to its
next observation, so any sampled transition can be checked for pairing and staleness.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from common.wire import Chunk, WireError, decode, encode
from replay.buffer import ChunkRejected, Geometry, ReplayBuffer, ReplayStorageError
from replay.dedup import DEDUP_WINDOW
from tests.helpers import stored_seqs

D = 8
ROWS_PER_SEQ = 1000
INC = "a1b2c3d4e5f60718293a4b5c6d7e8f90"  # an incarnation: what str(session.zid()) looks like


def make_chunk(actor: str, seq: int, k: int = 16, d: int = D, layout: str = "nstep", n: int = 2,
               incarnation: str = INC) -> Chunk:
    """A chunk of k transitions; layout "nstep": M = k + n rows, next = obs + n (one env's segment);
    "pairs": M = 2k rows, next = obs + 1 (observations dominate, the obs ring binds first)."""
    if layout == "nstep":
        m, obs_index, delta = k + n, np.arange(k, dtype=np.int32), n
    else:
        m, obs_index, delta = 2 * k, 2 * np.arange(k, dtype=np.int32), 1
    ids = seq * ROWS_PER_SEQ + np.arange(m, dtype=np.float32)
    obs = np.repeat(ids[:, None], d, axis=1).astype(np.float32)
    return Chunk(actor=actor, seq=seq, weights_version=0, obs=obs, obs_index=obs_index,
                 next_obs_index=(obs_index + delta).astype(np.int32), action=np.full(k, delta, dtype=np.int64),
                 reward=ids[obs_index].astype(np.float32), discount=np.full(k, 0.98, dtype=np.float32),
                 incarnation=incarnation)


def check_batch(batch, live_seqs: set[int] | None = None) -> None:
    """Every sampled transition pairs its own observations, and comes from a live chunk."""
    assert batch.obs.dtype == np.float32 and batch.next_obs.dtype == np.float32
    assert not np.isnan(batch.obs).any() and not np.isnan(batch.next_obs).any()
    assert (batch.obs == batch.obs[:, :1]).all()  # a whole row, not a mix of rows
    np.testing.assert_array_equal(batch.obs[:, 0], batch.reward)
    np.testing.assert_array_equal(batch.next_obs[:, 0], batch.obs[:, 0] + batch.action)
    np.testing.assert_array_equal(batch.discount, np.float32(0.98))
    if live_seqs is not None:
        assert set((batch.obs[:, 0] // ROWS_PER_SEQ).astype(int)) <= live_seqs


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def announced(buf: ReplayBuffer, actors=("a0", "a1", "a2")) -> ReplayBuffer:
    """`buf` with incarnation INC of each of `actors` announced (as their tokens would)."""
    for actor in actors:
        assert buf.announce(actor, INC)
    return buf


def new_buffer(path: Path, capacity: int = 500, actors=("a0", "a1", "a2"), **kw) -> ReplayBuffer:
    geometry = Geometry.for_capacity(capacity, D, kw.pop("obs_dtype", "float32"), max_actors=kw.pop("max_actors", 8))
    return announced(ReplayBuffer.create(path, geometry, **kw), actors)


def test_sampled_next_obs_is_n_steps_later(tmp_path, rng):
    buf = new_buffer(tmp_path / "r", capacity=500)
    for seq in range(20):
        assert buf.insert(make_chunk("a0", seq, k=16, n=2)) == "stored"
    assert len(buf) == 320
    batch = buf.sample(256, rng)
    check_batch(batch, set(range(20)))
    assert (batch.action == 2).all()
    assert buf.stats().sampled == 256


@pytest.mark.parametrize("layout", ["nstep", "pairs"])
def test_fifo_eviction_never_returns_stale_observations(tmp_path, rng, layout):
    buf = new_buffer(tmp_path / "r", capacity=200)
    sizes = [1 + (7 * s) % 30 for s in range(120)]
    for seq, k in enumerate(sizes):
        assert buf.insert(make_chunk("a0", seq, k=k, layout=layout)) == "stored"
        live = buf.live_chunks()
        seqs = [s for *_, s in live]
        assert seqs == list(range(seqs[0], seq + 1))  # FIFO: the newest chunks, in order
        assert len(buf) == sum(sizes[s] for s in seqs) <= 200
        check_batch(buf.sample(64, rng), set(seqs))
    # the ring is well used: at least the capacity minus the largest chunk (the obs ring may bind first)
    obs_per_transition = 2 if layout == "pairs" else 1.2
    assert len(buf) >= min(200, 220 / obs_per_transition) - 60
    transitions = buf.live_transitions()
    assert not np.isnan(transitions["obs"]).any() and not np.isnan(transitions["next_obs"]).any()


def test_dedup_out_of_order_resends_and_window(tmp_path):
    buf = new_buffer(tmp_path / "r", max_seq_ahead=8)
    statuses = [buf.insert(make_chunk("a0", s, k=2)) for s in (0, 2, 1, 1, 0, 5, 3, 4, 2)]
    assert statuses == ["stored", "stored", "stored", "duplicate", "duplicate", "stored", "stored", "stored",
                        "duplicate"]
    assert buf.insert(make_chunk("a1", 0, k=2)) == "stored"  # seqs are per incarnation
    assert stored_seqs(buf, "a0") == [0, 2, 1, 5, 3, 4]
    assert buf.stats().duplicates == 3 and buf.stats().inserted_chunks == 7
    assert buf.contains("a0", INC, 4) and not buf.contains("a0", INC, 6) and not buf.contains("nobody", INC, 0)


def test_a_seq_far_ahead_is_refused_not_slid_to(tmp_path):
    """Attack 4: one chunk with seq 2^63-1 under a real incarnation must not make later chunks duplicates."""
    buf = new_buffer(tmp_path / "r", capacity=5000, max_seq_ahead=8)
    for seq in range(5):
        assert buf.insert(make_chunk("a0", seq, k=2)) == "stored"
    for seq in (2**63 - 1, 4 + 9, 10**6):
        with pytest.raises(ChunkRejected) as refused:
            buf.insert(make_chunk("a0", seq, k=2))
        assert refused.value.reason == "seq"
    with pytest.raises(ChunkRejected, match="seq"):
        buf.insert(make_chunk("a2", 8, k=2))  # a new incarnation starts at 0: at most 8 ahead of nothing
    assert [buf.insert(make_chunk("a0", s, k=2)) for s in (5, 12, 6, 12)] == ["stored"] * 3 + ["duplicate"]
    # the window follows the highest stored seq; one far below it is refused too (no actor still sends it)
    for top in range(20, 20 + DEDUP_WINDOW + 8, 8):
        assert buf.insert(make_chunk("a0", top, k=1)) == "stored"
    with pytest.raises(ChunkRejected, match="below its window"):
        buf.insert(make_chunk("a0", 7, k=2))
    stats = buf.stats()
    assert (stats.implausible, stats.rejected, stats.duplicates) == (5, 5, 1)
    assert stored_seqs(buf, "a0")[:8] == [0, 1, 2, 3, 4, 5, 12, 6]


def test_chunks_of_unannounced_incarnations_are_refused(tmp_path):
    """Attack 5: chunks under new ids (or an old incarnation) never take a dedup row."""
    buf = new_buffer(tmp_path / "r", capacity=100, actors=("a0",), max_actors=4)
    for i in range(2000):
        with pytest.raises(ChunkRejected) as refused:
            buf.insert(make_chunk(f"stranger-{i}", 0, k=1, incarnation=f"{i:032x}"))
        assert refused.value.reason == "unannounced"
    with pytest.raises(ChunkRejected, match="unannounced"):
        buf.insert(make_chunk("a0", 0, k=1, incarnation="ffff"))  # a real actor id, another incarnation
    assert buf.stats().actors == 0 and buf.stats().unannounced == 2001 and len(buf) == 0
    assert buf.insert(make_chunk("a0", 0, k=4)) == "stored"
    buf.retire("a0", INC)  # its token vanished: nothing more from it
    with pytest.raises(ChunkRejected, match="unannounced"):
        buf.insert(make_chunk("a0", 1, k=4))
    assert buf.announce("a0", INC)  # the same session's token back (a reconnect): its window is kept
    assert buf.insert(make_chunk("a0", 0, k=4)) == "duplicate"
    buf.retire("a0", INC)
    assert buf.announce("a0", "b0") and buf.insert(make_chunk("a0", 0, k=4, incarnation="b0")) == "stored"
    assert [i for _, i, _ in buf.live_chunks()] == [INC, "b0"]


def test_retired_rows_are_reused_once_their_chunks_left_the_buffer(tmp_path):
    buf = new_buffer(tmp_path / "r", capacity=40, actors=("a0", "a1"), max_actors=2)
    assert buf.insert(make_chunk("a0", 0, k=8)) == "stored"
    assert buf.insert(make_chunk("a1", 0, k=8)) == "stored"
    assert not buf.announce("a2", INC)  # as many incarnations announced as the table holds
    buf.retire("a0", INC)
    assert buf.announce("a2", INC)
    with pytest.raises(ChunkRejected) as refused:  # a0's row still names stored chunks
        buf.insert(make_chunk("a2", 0, k=8))
    assert refused.value.reason == "full"
    for seq in range(1, 5):  # a1's chunks push a0's out of the buffer
        assert buf.insert(make_chunk("a1", seq, k=8)) == "stored"
    assert all(actor == "a1" for actor, _, _ in buf.live_chunks())
    assert buf.insert(make_chunk("a2", 0, k=8)) == "stored"  # in a0's old row
    assert buf.stats().actors == 2
    assert buf.live_chunks()[-1] == ("a2", INC, 0)
    buf.close()
    again = announced(ReplayBuffer.open(tmp_path / "r"), ("a1", "a2"))
    assert again.insert(make_chunk("a2", 0, k=8)) == "duplicate" and again.insert(make_chunk("a1", 4, k=8)) == (
        "duplicate")
    again.close()


def test_invalid_chunks_are_rejected_and_not_stored(tmp_path):
    buf = new_buffer(tmp_path / "r", capacity=100)
    good = make_chunk("a0", 0, k=4)
    # what the wire decoder refuses never reaches the buffer (replay/service.py decodes every chunk)
    malformed = {
        "index": Chunk(**{**good.__dict__, "next_obs_index": np.array([1, 2, 3, 6], np.int32)}),
        "nan": Chunk(**{**good.__dict__, "reward": np.array([0, np.nan, 0, 0], np.float32)}),
        "negative seq": make_chunk("a0", -1, k=4),
        "length": Chunk(**{**good.__dict__, "discount": np.ones(3, np.float32)}),
        "incarnation": make_chunk("a0", 0, k=4, incarnation="not-a-zid"),
        "no incarnation": make_chunk("a0", 0, k=4, incarnation=""),
    }
    for chunk in malformed.values():
        with pytest.raises(WireError):
            decode(encode(chunk, "run"), Chunk, "run", obs_size=D)
    # what does not fit this storage is refused by the buffer
    long_id, long_incarnation = "a" * 65, "f" * 33
    buf.announce(long_id, INC)
    buf.announce("a0", long_incarnation)
    bad = {
        "obs size": Chunk(**{**good.__dict__, "obs": np.zeros((6, D + 1), np.float32)}),
        "too big": make_chunk("a0", 1, k=101),
        "actor id": make_chunk(long_id, 0, k=4),
        "incarnation": make_chunk("a0", 0, k=4, incarnation=long_incarnation),
    }
    for name, chunk in bad.items():
        with pytest.raises(ChunkRejected) as refused:
            buf.insert(chunk)
        assert refused.value.reason == "fit"
        assert len(buf) == 0, name
    assert buf.stats().rejected == len(bad)
    assert buf.insert(make_chunk("a0", 0, k=4)) == "stored"
    assert buf.insert(make_chunk("a0", 0, k=4)) == "duplicate"


def test_unwritten_slots_hold_sentinels(tmp_path):
    buf = new_buffer(tmp_path / "r", capacity=100)
    buf.insert(make_chunk("a0", 0, k=10))  # 12 observation rows, 10 transitions
    buf.close()
    g = buf.geometry
    obs = np.memmap(tmp_path / "r" / "obs.bin", dtype=np.float32, mode="r", shape=(g.obs_capacity, D))
    assert not np.isnan(obs[:12]).any() and np.isnan(obs[12:]).all()
    reward = np.memmap(tmp_path / "r" / "reward.bin", dtype=np.float32, mode="r", shape=(g.capacity,))
    assert not np.isnan(reward[:10]).any() and np.isnan(reward[10:]).all()
    slots = np.memmap(tmp_path / "r" / "obs_slot.bin", dtype=np.int32, mode="r", shape=(g.capacity,))
    assert (slots[10:] == -1).all()


def test_reopen_after_close_carries_on(tmp_path, rng):
    buf = new_buffer(tmp_path / "r", capacity=300)
    for seq in range(30):
        buf.insert(make_chunk("a0", seq, k=16))
    before = buf.live_transitions()
    stats = buf.stats()
    buf.close()
    again = ReplayBuffer.open(tmp_path / "r", buf.geometry)
    assert again.stats() == dataclasses.replace(stats, live_incarnations=0)  # tokens are announced anew
    announced(again)
    after = again.live_transitions()
    for key in before:
        np.testing.assert_array_equal(before[key], after[key])
    assert again.insert(make_chunk("a0", 29)) == "duplicate"
    assert again.insert(make_chunk("a0", 30)) == "stored"
    check_batch(again.sample(128, rng), set(range(30 - 300 // 16, 31)))
    again.close()


def test_reopen_with_other_geometry_is_a_clear_error(tmp_path):
    new_buffer(tmp_path / "r", capacity=100).close()
    with pytest.raises(ReplayStorageError, match="capacity: stored 100 vs requested 200"):
        ReplayBuffer.open(tmp_path / "r", Geometry.for_capacity(200, D, max_actors=8))
    with pytest.raises(ReplayStorageError, match="no replay buffer"):
        ReplayBuffer.open(tmp_path / "empty")
    with pytest.raises(ReplayStorageError, match="already holds"):
        new_buffer(tmp_path / "r", capacity=100)


class _Crash(Exception):
    pass


@pytest.mark.parametrize("crash_at_commit", [1, 2])
def test_insert_interrupted_before_its_commit_is_not_stored(tmp_path, crash_at_commit):
    """A process dying inside insert (before the header commit) reopens as if the insert never began."""
    buf = new_buffer(tmp_path / "r", capacity=100)
    for seq in range(8):  # 8 x 16 > 100: the next insert evicts, so it commits twice
        buf.insert(make_chunk("a0", seq))
    committed_chunks = buf.live_chunks()
    calls = {"n": 0}
    real_commit = buf._commit

    def dying_commit():
        calls["n"] += 1
        if calls["n"] == crash_at_commit:
            raise _Crash
        real_commit()

    buf._commit = dying_commit
    with pytest.raises(_Crash):
        buf.insert(make_chunk("a0", 8))
    # reopen beside the "dead" instance (never closed, like a SIGKILLed process)
    again = announced(ReplayBuffer.open(tmp_path / "r"))
    expected = committed_chunks[1:] if crash_at_commit == 2 else committed_chunks  # eviction committed or not
    assert again.live_chunks() == expected
    assert not again.contains("a0", INC, 8)
    assert again.insert(make_chunk("a0", 8)) == "stored"
    assert stored_seqs(again, "a0").count(8) == 1
    check_batch(again.sample(200, np.random.default_rng(1)), {s for *_, s in again.live_chunks()})


def test_torn_header_falls_back_to_the_previous_commit(tmp_path):
    buf = new_buffer(tmp_path / "r", capacity=200)
    for seq in range(5):
        buf.insert(make_chunk("a0", seq))
    gen = buf._h.gen
    # damage the newest header slot as a half-finished write would
    header = np.memmap(tmp_path / "r" / "header.bin", dtype=np.uint8, mode="r+")
    header[(gen % 2) * 128 + 20] ^= 0xFF
    header.flush()
    again = announced(ReplayBuffer.open(tmp_path / "r"))
    assert [s for *_, s in again.live_chunks()] == [0, 1, 2, 3]
    assert not again.contains("a0", INC, 4)
    assert again.insert(make_chunk("a0", 4)) == "stored"


def test_float16_storage(tmp_path, rng):
    buf = new_buffer(tmp_path / "r", capacity=100, obs_dtype="float16")
    buf.insert(make_chunk("a0", 1, k=20))  # ids 1000..1021 are exact in float16
    check_batch(buf.sample(64, rng), {1})
    with pytest.raises(ChunkRejected, match="float16"):
        buf.insert(make_chunk("a0", 100, k=20))  # ids near 100000 overflow float16


CHILD = textwrap.dedent("""
    import sys
    from replay.buffer import Geometry, ReplayBuffer
    from tests.replay.test_buffer import D, announced, make_chunk
    buf = announced(ReplayBuffer.create(sys.argv[1], Geometry.for_capacity(100_000, D, max_actors=8)))
    seq = 0
    while True:
        status = buf.insert(make_chunk("a%d" % (seq % 3), seq // 3, k=8))
        print("ack", seq % 3, seq // 3, status, flush=True)
        seq += 1
""")


def test_sigkill_mid_run_loses_no_acknowledged_chunk(tmp_path):
    storage = tmp_path / "r"
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(storage)], stdout=subprocess.PIPE, text=True,
                             cwd=Path(__file__).resolve().parents[2])
    acked: list[tuple[str, str, int]] = []
    deadline = time.monotonic() + 30
    try:
        while len(acked) < 600 and time.monotonic() < deadline:
            line = child.stdout.readline()
            if not line:
                break
            _, actor, seq, status = line.split()
            assert status == "stored"
            acked.append((f"a{actor}", INC, int(seq)))
        os.kill(child.pid, signal.SIGKILL)  # mid-run: the child is inserting as fast as it can
        for line in child.stdout:  # acks already written before the kill count too
            if not line.endswith("\n"):  # the kill cut the pipe's buffer mid-line: not an ack
                break
            _, actor, seq, _ = line.split()
            acked.append((f"a{actor}", INC, int(seq)))
    finally:
        child.kill()
        child.wait(10)
    assert len(acked) >= 600
    buf = announced(ReplayBuffer.open(storage))
    live = buf.live_chunks()
    assert len(live) == len(set(live)), "a chunk is stored twice"
    assert set(acked) <= set(live), "an acknowledged chunk is lost"
    assert len(live) - len(acked) <= 1  # at most the one in flight was stored without its ack
    # the actors resend what they had not seen acknowledged: nothing is stored twice
    for actor, _, seq in acked[-5:]:
        assert buf.insert(make_chunk(actor, seq, k=8)) == "duplicate"
    check_batch(buf.sample(256, np.random.default_rng(2)))
    buf.close()
