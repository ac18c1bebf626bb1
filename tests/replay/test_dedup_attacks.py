"""Attacks 4 and 5 of issue 16 against `python -m replay` over zenoh: a peer with a session in the run
can neither poison an actor's dedup window nor fill the dedup table.

A stranger without the run's credentials cannot open a session to it at all (tests/test_trust_auth.py),
so the "stranger" here is the worst case that remains: a peer logged in with the actor password.

4. Chunks under a real actor's announced incarnation with seq 2^63-1 (or any seq beyond its window):
   refused as implausible ("seq"); the actor's later chunks are still stored and acknowledged.
5. Thousands of one-transition chunks under new actor ids: refused ("unannounced", an error reply),
   no dedup row taken; once an actor is gone its incarnation is refused too, and its replacement
   (same actor id, a new session) has every chunk acknowledged and stored.
"""

from __future__ import annotations

import signal
import threading

import numpy as np
import pytest
import zenoh

from actors.sender import ChunkSender
from common.holders import TokenHolders
from common.keys import Keys
from common.transport import close_session, open_run_session
from common.wire import Ack, decode, encode
from replay.buffer import ReplayBuffer
from tests.faults.harness import announce_actor, test_chunk_payload
from tests.helpers import stored_seqs, wait_for, wait_idle
from tests.replay.test_service import OBS, RUN, start_replay_process, wait_for_replay
from tests.run_network import run_hub

KEYS = Keys("arenaz", RUN)


def _stamped(rng, actor: str, incarnation: str, seq: int, k: int = 10) -> bytes:
    chunk = test_chunk_payload(rng, OBS, k=k)
    chunk.actor, chunk.incarnation, chunk.seq = actor, incarnation, seq
    return encode(chunk, RUN)


def _replies(session: zenoh.Session, payloads: list[bytes], window: int = 64) -> tuple[list[Ack], list[bytes]]:
    """Send each payload to replay/insert (up to `window` queries outstanding): (acks, error replies)."""
    acks: list[Ack] = []
    errors: list[bytes] = []
    lock = threading.Lock()
    slots = threading.Semaphore(window)

    def on_reply(reply: zenoh.Reply) -> None:
        with lock:
            if reply.ok is not None:
                acks.append(decode(reply.ok.payload.to_bytes(), Ack, RUN))
            else:
                errors.append(reply.err.payload.to_bytes())

    for p in payloads:
        slots.acquire()
        session.get(KEYS.replay_insert, zenoh.handlers.Callback(on_reply, slots.release), payload=p, timeout=10.0)
    for _ in range(window):
        slots.acquire()
    return acks, errors


class _Sender(ChunkSender):
    """An actor's sender, believing acks only from the holder of the replay's token."""

    def __init__(self, session: zenoh.Session, actor: str):
        self.holders = TokenHolders(session, KEYS, "replay", "0")
        super().__init__(session, KEYS.replay_insert, RUN, actor, ack_timeout_s=1.0, replay=self.holders)

    def close(self, flush_timeout: float = 2.0) -> int:
        left = super().close(flush_timeout)
        self.holders.close()
        return left


def _send(sender: ChunkSender, rng, n: int) -> None:
    for _ in range(n):
        assert sender.submit(test_chunk_payload(rng, OBS, k=10), 0) is not None
    assert wait_idle(sender, 60), sender.counters()


@pytest.fixture
def replay(tmp_path):
    """`python -m replay` on a fresh run dir, and two sessions logged in as actors: the test's own actor
    and a stranger holding the actor password."""
    with run_hub(tmp_path, RUN) as hub:
        proc = start_replay_process(hub, tmp_path)
        sessions = [open_run_session(hub.zenoh, "actor") for _ in range(2)]
        try:
            for s in sessions:  # each session has seen the replay's declarations
                wait_for_replay(s, KEYS)
            yield proc, hub, sessions
        finally:
            for s in sessions:
                close_session(s)
            if proc.poll() is None:
                proc.kill()
            proc.wait(10)


def _stop(proc, storage) -> ReplayBuffer:
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(20) == 0, proc.stderr.read()[-2000:]
    return ReplayBuffer.open(storage)


@pytest.mark.timeout(120)
def test_a_far_ahead_seq_under_a_real_incarnation_does_not_poison_it(replay, tmp_path):
    proc, _, (actor, stranger) = replay
    rng = np.random.default_rng(4)
    token = announce_actor(actor, KEYS, "actor-0")
    sender = _Sender(actor, "actor-0")
    _send(sender, rng, 20)
    zid = str(actor.zid())  # anyone who sees the token knows it
    forged_seqs = [2**63 - 1, 20 + 65, 10**12]  # highest stored is 19; an actor has at most 64 chunks in flight
    acks, errors = _replies(stranger, [_stamped(rng, "actor-0", zid, s) for s in forged_seqs])
    assert errors == [] and [a.status for a in acks] == ["rejected"] * 3
    assert all(a.reason.startswith("seq:") for a in acks), acks
    acks_own, errors_own = _replies(stranger, [_stamped(rng, "actor-0", str(stranger.zid()), s) for s in forged_seqs])
    assert acks_own == [] and len(errors_own) == 3 and all(e.startswith(b"unannounced") for e in errors_own)
    _send(sender, rng, 100)
    counters = sender.counters()
    sender.close(0.0)
    token.undeclare()
    with _stop(proc, tmp_path / "replay") as buffer:
        stats = buffer.stats()
        seqs = stored_seqs(buffer, "actor-0")
    assert (counters.acked, counters.duplicates, counters.rejected, counters.unacked) == (120, 0, 0, 0)
    assert seqs == list(range(120)), "an acknowledged chunk is missing or doubled"
    assert (stats.implausible, stats.unannounced, stats.actors) == (3, 3, 1)
    print(f"\nattack 4: forged 6 chunks with seqs {forged_seqs} (3 under the real incarnation: refused as "
          f"implausible; 3 under the stranger's own: refused as unannounced); the actor sent {counters.sent}, "
          f"acknowledged {counters.acked} ({counters.duplicates} as duplicate), stored {len(seqs)}")


@pytest.mark.timeout(180)
def test_chunks_under_new_ids_are_refused_and_a_replacement_actor_is_stored(replay, tmp_path):
    proc, hub, (first, stranger) = replay
    rng = np.random.default_rng(5)
    first_zid = str(first.zid())
    first_token = announce_actor(first, KEYS, "actor-0")  # (a token lives as long as its object)
    sender = _Sender(first, "actor-0")
    _send(sender, rng, 10)
    sender.close(0.0)
    close_session(first)  # the actor is gone: its token vanishes, its incarnation is retired
    del first_token

    def old_incarnation_refused() -> bool:  # (while it is live, this seq is refused as implausible)
        _, errors = _replies(stranger, [_stamped(rng, "actor-0", first_zid, 10**12)])
        return bool(errors) and errors[0].startswith(b"unannounced")

    assert wait_for(old_incarnation_refused, 20), "the gone actor's incarnation is still taken"
    flood = [_stamped(rng, f"stranger-{i}", f"{i:032x}", 0, k=1) for i in range(4100)]  # > max_actors (4096)
    acks, errors = _replies(stranger, flood)
    assert acks == [] and len(errors) == len(flood) and all(e.startswith(b"unannounced") for e in errors)
    replacement = open_run_session(hub.zenoh, "actor")
    try:
        wait_for_replay(replacement, KEYS)
        token = announce_actor(replacement, KEYS, "actor-0")
        sender = _Sender(replacement, "actor-0")
        _send(sender, rng, 50)
        counters = sender.counters()
        sender.close(0.0)
        new_zid = str(replacement.zid())
        token.undeclare()
    finally:
        close_session(replacement)
    with _stop(proc, tmp_path / "replay") as buffer:
        stats = buffer.stats()
        live = buffer.live_chunks()
    assert (counters.acked, counters.rejected, counters.unacked) == (50, 0, 0)
    assert [s for a, i, s in live if (a, i) == ("actor-0", new_zid)] == list(range(50))
    assert [s for a, i, s in live if (a, i) == ("actor-0", first_zid)] == list(range(10))
    assert len(live) == 60 and stats.actors == 2
    assert stats.unannounced >= len(flood) + 1
    print(f"\nattack 5: stranger sent {len(flood)} chunks under new ids: {len(errors)} refused (unannounced), "
          f"0 acknowledged, dedup rows in use {stats.actors}; the replacement actor sent {counters.sent}, "
          f"acknowledged {counters.acked}, stored {sum(1 for a, i, _ in live if i == new_zid)}")
