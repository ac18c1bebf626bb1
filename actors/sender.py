"""Reliable chunk delivery to the replay service: query, wait for the ack, resend until it comes.

`ChunkSender` owns one worker thread. `submit` hands it a chunk and returns at once, unless
`max_unacked` chunks are already waiting for their ack: then it blocks (stated policy: block =
backpressure; the simulation only waits when the replay service has been unreachable for a while).

The worker sends each chunk as a zenoh query on `replay/insert` (the chunk is the query payload,
the reply an `Ack`), with up to `max_inflight` queries outstanding at once so throughput is not one
round trip per chunk. A chunk stays in memory until the replay answers "stored" or "duplicate";
a query that ends without an ack (no replay service, a time-out, an error reply, a garbled ack) is
retried after a backoff that doubles up to `ack_timeout_s`, forever: the replay service may be
restarting. "rejected" means the replay will never take it: the chunk is dropped, counted, logged.
An ack with `hold_s` > 0 (the replay's `replay.limit_inserts`: the actors run ahead of the learner)
makes the next `submit` wait until that long after the ack came; the time waited is counted (`held_s`).
An ack counts only from the session holding the replay's liveliness token (`common/holders.py`):
a reply from any other session is dropped and counted (`from_strangers`), and the chunk is resent.

Sequence numbers start at 0 per sender and follow submission order. Every chunk names its
incarnation, the session's zenoh id (which the actor's liveliness token announces); (actor,
incarnation, seq) is the replay's dedup key, so a resend of a chunk that was stored but whose ack
was lost is harmless, and a restarted actor (a new session) starts a new sequence.
Zenoh callbacks only put events on a queue; every zenoh call happens on the worker thread.
"""

from __future__ import annotations

import itertools
import logging
import queue
import threading
import time
from dataclasses import dataclass

import zenoh

from common import wire
from common.holders import TokenHolders, replier_zid

log = logging.getLogger(__name__)

MIN_BACKOFF_S = 0.05


@dataclass(frozen=True)
class SenderCounters:
    """A snapshot of the sender's counters."""

    sent: int  # chunks sent at least once
    acked: int  # chunks the replay answered "stored" or "duplicate"
    resent: int  # repeated sends (time-outs, no replay, lost acks)
    rejected: int  # chunks the replay refused ("rejected"): dropped
    unacked: int  # submitted, neither acked nor rejected yet (kept in memory)
    duplicates: int  # acks that said "duplicate" (an earlier send was stored, its ack lost)
    bad_acks: int  # replies that were not a valid ack of the chunk asked about
    from_strangers: int  # replies from a session that does not hold the replay's token: dropped
    held_s: float = 0.0  # seconds `submit` waited because the replay's acks asked it to (hold_s)


class _Entry:
    __slots__ = ("seq", "chunk", "data", "attempts", "token", "due", "sent_at")

    def __init__(self, seq: int, chunk: wire.Chunk):
        self.seq = seq
        self.chunk: wire.Chunk | None = chunk
        self.data: bytes | None = None
        self.attempts = 0
        self.token: int | None = None  # the attempt in flight, if any
        self.due = 0.0  # monotonic time of the next attempt
        self.sent_at = 0.0


class ChunkSender:
    """Sends chunks to `key` (the run's `replay/insert`) and keeps each one until it is acked.

    Args:
        session: an open zenoh session (not closed by the sender).
        key: the replay insert key expression.
        run: the run id written into every message.
        actor_id: this actor's id (the dedup key with `seq`).
        ack_timeout_s: query time-out; also the longest retry backoff.
        max_unacked: `submit` blocks while this many chunks wait for their ack.
        max_inflight: queries outstanding at once.
        replay: the holders of the replay's liveliness token, the only sessions whose acks count.
        via: the session the queries go through, when not `session`: the replay's insert network
            (`common.transport.open_insert_session`, one hop). `session` names the incarnation.
    """

    def __init__(self, session: zenoh.Session, key: str, run: str, actor_id: str, ack_timeout_s: float = 2.0,
                 max_unacked: int = 64, max_inflight: int = 8, *, replay: TokenHolders,
                 via: zenoh.Session | None = None):
        if ack_timeout_s <= 0 or max_unacked < 1 or max_inflight < 1:
            raise ValueError("ack_timeout_s must be > 0, max_unacked and max_inflight >= 1")
        self._session = session if via is None else via
        self._key = key
        self._run = run
        self._actor = actor_id
        self._incarnation = str(session.zid())
        self._ack_timeout = float(ack_timeout_s)
        self._max_unacked = max_unacked
        self._max_inflight = max_inflight
        self._replay = replay
        self._events: queue.SimpleQueue = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._space = threading.Condition(self._lock)  # notified whenever a chunk leaves `unacked`
        self._next_seq = 0
        self._unacked = 0
        self._sent = self._acked = self._resent = self._rejected = self._duplicates = self._bad_acks = 0
        self._from_strangers = 0
        self._hold_until = 0.0  # monotonic time before which `submit` waits (the last ack's hold_s)
        self._held_s = 0.0
        self._stopping = False
        self._flush_deadline = 0.0
        self._tokens = itertools.count()
        self._thread = threading.Thread(target=self._run_worker, name=f"chunk-sender-{actor_id}", daemon=True)
        self._thread.start()

    @property
    def max_unacked(self) -> int:
        return self._max_unacked

    # ---- producer side ------------------------------------------------------------------
    def submit(self, chunk: wire.Chunk, weights_version: int, abort: threading.Event | None = None) -> int | None:
        """Stamp `chunk` with this actor's id and incarnation, the next seq and `weights_version`; queue it.

        Returns its seq. Blocks while `max_unacked` chunks wait for acks, and while an ack's hold lasts;
        returns None (the chunk is not taken) when `abort` is set or the sender closes while waiting.
        The sender owns the chunk from here on: the caller must not change it.
        """
        with self._space:
            while True:
                if self._stopping or (abort is not None and abort.is_set()):
                    return None
                hold = self._hold_until - time.monotonic()
                if hold > 0:
                    waited_from = time.monotonic()
                    self._space.wait(min(hold, 0.1))
                    self._held_s += time.monotonic() - waited_from
                elif self._unacked >= self._max_unacked:
                    self._space.wait(0.1)
                else:
                    break
            if self._stopping:
                return None
            seq = self._next_seq
            self._next_seq += 1
            self._unacked += 1
        chunk.actor, chunk.seq, chunk.weights_version = self._actor, seq, int(weights_version)
        chunk.incarnation = self._incarnation
        self._events.put(("new", _Entry(seq, chunk)))
        return seq

    def counters(self) -> SenderCounters:
        with self._lock:
            return SenderCounters(self._sent, self._acked, self._resent, self._rejected, self._unacked,
                                  self._duplicates, self._bad_acks, self._from_strangers, self._held_s)

    def close(self, flush_timeout: float = 2.0) -> int:
        """Try for up to `flush_timeout` s to get the remaining chunks acked, then stop the worker.

        Returns how many chunks were left unacknowledged (lost with this process).
        """
        with self._space:
            first = not self._stopping
            if first:
                self._stopping = True
                self._flush_deadline = time.monotonic() + max(0.0, flush_timeout)
            self._space.notify_all()
        self._events.put(("wake",))
        self._thread.join(max(0.0, flush_timeout) + 2.0)
        left = self.counters().unacked
        if left and first:
            log.warning("chunk sender %s closed with %d unacknowledged chunk(s)", self._actor, left)
        return left

    # ---- worker -------------------------------------------------------------------------
    def _run_worker(self) -> None:
        pending: dict[int, _Entry] = {}  # seq -> entry, in seq order (dicts keep insertion order)
        inflight: dict[int, tuple[int, float]] = {}  # token -> (seq, sent_at)
        backoff = MIN_BACKOFF_S
        while True:
            now = time.monotonic()
            timeout = 0.1
            if len(inflight) < self._max_inflight:
                for e in pending.values():
                    if e.token is None:
                        timeout = min(timeout, max(0.0, e.due - now))
            try:
                events = [self._events.get(timeout=max(timeout, 0.001))]
            except queue.Empty:
                events = []
            while True:
                try:
                    events.append(self._events.get_nowait())
                except queue.Empty:
                    break
            now = time.monotonic()
            for ev in events:
                kind = ev[0]
                if kind == "new":
                    pending[ev[1].seq] = ev[1]
                elif kind == "ack":
                    _, token, seq, data, zid = ev
                    entry = pending.get(seq)
                    if entry is not None and self._take_ack(entry, data, zid):
                        del pending[seq]
                        backoff = MIN_BACKOFF_S
                elif kind == "done":
                    _, token, seq = ev
                    inflight.pop(token, None)
                    entry = pending.get(seq)
                    if entry is not None and entry.token == token:
                        entry.token = None  # ended without an ack: retry after the backoff
                        entry.due = now + backoff
                        backoff = min(backoff * 2, self._ack_timeout)
            # A query whose end never got reported (should not happen) is given up after a grace time.
            for token, (seq, sent_at) in list(inflight.items()):
                if now - sent_at > self._ack_timeout + 2.0:
                    del inflight[token]
                    entry = pending.get(seq)
                    if entry is not None and entry.token == token:
                        entry.token = None
                        entry.due = now
            with self._lock:
                stopping, deadline = self._stopping, self._flush_deadline
            if stopping and (not pending or now >= deadline):
                return
            dropped = []
            for entry in pending.values():
                if len(inflight) >= self._max_inflight:
                    break
                if entry.token is None and entry.due <= now:
                    token = self._launch(entry, now)
                    if token is not None:
                        inflight[token] = (entry.seq, now)
                    elif entry.data is None:
                        dropped.append(entry.seq)
            for seq in dropped:
                del pending[seq]

    def _launch(self, entry: _Entry, now: float) -> int | None:
        if entry.data is None:
            try:
                entry.data = wire.encode(entry.chunk, self._run)
            except Exception as e:  # a chunk that cannot be encoded is a bug upstream: drop and count
                log.error("chunk %d of %s cannot be encoded (%s); dropped", entry.seq, self._actor, e)
                self._finish(entry, rejected=True)
                return None
            entry.chunk = None
        token = next(self._tokens)
        events, seq = self._events, entry.seq

        def on_reply(reply: zenoh.Reply) -> None:
            ok = reply.ok
            events.put(("ack", token, seq, ok.payload.to_bytes() if ok is not None else None, replier_zid(reply)))

        def on_done() -> None:
            events.put(("done", token, seq))

        try:
            # every reply, not one per key: a stranger's must not displace the replay's (consolidation)
            self._session.get(self._key, zenoh.handlers.Callback(on_reply, on_done), payload=entry.data,
                              timeout=self._ack_timeout, congestion_control=zenoh.CongestionControl.BLOCK,
                              consolidation=zenoh.ConsolidationMode.NONE)
        except Exception as e:  # closed session, transient transport error: retry later
            log.debug("query for chunk %d failed to start: %s", entry.seq, e)
            entry.due = now + self._ack_timeout
            return None
        entry.token = token
        entry.sent_at = now
        entry.attempts += 1
        with self._lock:
            if entry.attempts == 1:
                self._sent += 1
            else:
                self._resent += 1
        return token

    def _take_ack(self, entry: _Entry, data: bytes | None, zid: str) -> bool:
        """Apply one reply to its chunk; True if the chunk is done with (acked or rejected)."""
        if data is None:
            return False  # an error reply: the query's end schedules the retry
        if not self._replay.holds(zid):
            with self._lock:
                self._from_strangers += 1
                n = self._from_strangers
            if n <= 10 or n % 1000 == 0:
                log.warning("dropped a reply to chunk %d from %s, which holds no replay token (so far: %d)",
                            entry.seq, zid or "an unnamed session", n)
            return False
        try:
            ack = wire.decode(data, wire.Ack, self._run)
        except wire.WireError as e:
            self._count_bad_ack(f"undecodable ack for chunk {entry.seq}: {e}")
            return False
        if ack.actor != self._actor or ack.seq != entry.seq:
            self._count_bad_ack(f"ack for {ack.actor}#{ack.seq} in reply to chunk {entry.seq}")
            return False
        if ack.status == "rejected":
            log.warning("replay rejected chunk %d of %s: %s", entry.seq, self._actor, ack.reason)
        if ack.hold_s > 0:
            with self._lock:
                self._hold_until = max(self._hold_until, time.monotonic() + ack.hold_s)
        self._finish(entry, rejected=ack.status == "rejected", duplicate=ack.status == "duplicate")
        return True

    def _count_bad_ack(self, why: str) -> None:
        with self._lock:
            self._bad_acks += 1
            n = self._bad_acks
        if n <= 10 or n % 1000 == 0:
            log.warning("%s (bad acks so far: %d)", why, n)

    def _finish(self, entry: _Entry, rejected: bool, duplicate: bool = False) -> None:
        entry.data = None
        with self._space:
            if rejected:
                self._rejected += 1
            else:
                self._acked += 1
                self._duplicates += duplicate
            self._unacked -= 1
            self._space.notify_all()
