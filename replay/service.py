"""The replay service: a `ReplayBuffer` served over zenoh.

It serves `replay/insert` and `replay/sample`, publishes `replay/stats`, takes the learner's priority
updates on `replay/priorities` (with `replay.prioritized`), ends on `control/stop` and
holds `alive/replay/0/<zid>` (the key table: `common/keys.py`). It watches the actors' liveliness
tokens `alive/actor/<actor>/<zid>`: a token announces an incarnation to the buffer, which takes
chunks only from announced incarnations; its disappearance retires it (`replay/dedup.py`).

Threads and queues (every queue bounded):
* insert queries wait in a zenoh `FifoChannel(replay.insert_queue)` served by one worker thread;
  when it is full zenoh's receive path blocks, which is back-pressure on the actors (policy: block,
  nothing dropped; actors hold their chunks until acknowledged anyway). With logins and
  `replay.insert_endpoint`, the replay's insert network (`common/trust.py`, chunks one hop) has its
  own queue and worker, the same way.
* sample queries wait in a `FifoChannel(replay.sample_queue)` served by another worker thread
  (policy: block; the learner has at most a few requests in flight).
* priority updates (`replay.prioritized` only) go to a `RingChannel(PRIORITY_QUEUE)` served by a
  third worker (policy: drop oldest; the learner publishes them with congestion control DROP too). A
  lost update is harmless: its transitions keep their previous priority until sampled again. Each is
  decoded, checked (positions already inserted, priorities finite, in [0, MAX_PRIORITY], at most a
  batch's worth) and applied; one naming a position never inserted is refused whole, positions
  overwritten since they were sampled are dropped; both are counted (`ReplayStats`, the log).
* control messages go to a `RingChannel(4)` polled by the main loop (policy: drop oldest).
* stats are latest-only: the main loop publishes the current counters (congestion control DROP).

Every payload is decoded inside `try/except WireError`; bad input is answered (Ack "rejected",
Batches "wait" with the reason), counted per reason and logged at most once per 10 s per reason.
A chunk of an unannounced incarnation is answered with an error reply instead of an Ack: its sender
retries it, so an actor whose token has not reached the replay yet loses nothing, and a stranger's
chunk is never stored.
The service stops on SIGINT/SIGTERM (the caller's stop event) or a control stop message: it closes
the session (which ends the workers), joins them and closes the buffer (header written).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np
import zenoh

from common.arena.observation import arena_layout
from common.config import Config, ConfigError
from common.keys import Keys
from common.transport import close_session, open_insert_session, open_run_session
from common.wire import (
    MAX_ID_CHARS,
    MAX_MESSAGE_BYTES,
    Ack,
    Batches,
    Chunk,
    Control,
    Plausibility,
    PriorityUpdate,
    ReplayStats,
    SampleRequest,
    WireError,
    decode,
    encode,
)
from replay.buffer import ChunkRejected, Geometry, PriorityRejected, ReplayBuffer
from replay.limiter import SampleToInsertLimiter
from replay.priorities import PrioritySettings

log = logging.getLogger("replay")

REJECT_LOG_PERIOD_S = 10.0
PRIORITY_QUEUE = 256  # priority updates waiting for the worker; more drop the oldest (harmless)


def obs_size_for(config: Config) -> int:
    """The observation size D this run's actors send (from the arena config)."""
    layout = arena_layout(config.arena)
    return layout.size


def storage_dir_for(config: Config) -> Path:
    """`replay.storage_dir`, else `<learner.run_dir>/replay`."""
    if config.replay.storage_dir:
        return Path(config.replay.storage_dir)
    run_dir = config.learner.run_dir
    if not run_dir:
        raise ConfigError("the replay service needs --run-dir (or replay.storage_dir) for its storage")
    return Path(run_dir) / "replay"


def open_buffer(config: Config, storage_dir: str | Path) -> ReplayBuffer:
    """Open the storage in `storage_dir` if present (geometry must match the config), else create it."""
    rc = config.replay
    geometry = Geometry.for_capacity(rc.capacity, obs_size_for(config), rc.obs_dtype, rc.obs_capacity_factor,
                                     rc.max_actors)
    priorities = (PrioritySettings(rc.priority_alpha, rc.priority_beta_start, rc.priority_beta_steps, rc.priority_eps)
                  if rc.prioritized else None)
    return ReplayBuffer.open_or_create(storage_dir, geometry, fsync=rc.fsync,
                                       max_seq_ahead=config.actor.max_unacked_chunks, priorities=priorities)


class Unanswered(Exception):
    """A query refused with an error reply (no Ack), so that its sender retries it later."""


class RejectLog:
    """Counts rejects per (what, reason); logs the first at once, then at most once per period."""

    def __init__(self, period_s: float = REJECT_LOG_PERIOD_S):
        self.period_s = period_s
        self.counts: Counter[tuple[str, str]] = Counter()
        self._last_logged: dict[tuple[str, str], tuple[float, int]] = {}
        self._lock = threading.Lock()

    def reject(self, what: str, reason: str, detail: str) -> None:
        key = (what, reason)
        now = time.monotonic()
        with self._lock:
            self.counts[key] += 1
            last = self._last_logged.get(key)
            if last is not None and now - last[0] < self.period_s:
                return
            since = self.counts[key] - (last[1] if last else 0)
            self._last_logged[key] = (now, self.counts[key])
        log.warning("rejected %s (%s): %s [%d in the last period, %d in total]", what, reason, detail[:200],
                    since, self.counts[key])


@dataclass
class _RateWindow:
    t: float
    inserted: int
    sampled: int


class ReplayService:
    """The zenoh side of the replay service; owns neither the session nor the buffer.

    `start()` declares the queryables, the stats publisher, the control subscriber and the
    liveliness token and starts the worker threads; `run(stop_event)` publishes stats and logs
    progress until the event is set or a control stop arrives. The caller closes the session
    (that ends the workers), then calls `join()`, then closes the buffer; `serve` does all of it.
    """

    def __init__(self, config: Config, buffer: ReplayBuffer, session: zenoh.Session, *, seed: int = 0,
                 log_period_s: float = 5.0):
        self.config = config
        self.buffer = buffer
        self.session = session
        self.keys = Keys(config.zenoh.namespace, config.zenoh.run_id)
        self.run_id = config.zenoh.run_id
        self.obs_size = buffer.geometry.obs_size
        self.plausible = Plausibility.for_config(config)  # what a chunk must hold to be believed
        rc = config.replay
        self.limiter = SampleToInsertLimiter(rc.samples_per_insert, rc.min_size, rc.samples_per_insert_tolerance,
                                             limit_inserts=rc.limit_inserts)
        self.holds = 0  # acks that asked their actor to wait (replay.limit_inserts)
        self._holds_lock = threading.Lock()  # two insert workers with an insert network
        self.rejects = RejectLog()
        self.waits: Counter[str] = Counter()  # sample requests answered "wait", by cause
        self.stats_period_s = rc.stats_period_s
        self.log_period_s = log_period_s
        self._rng = np.random.default_rng(seed)
        self._threads: list[threading.Thread] = []
        self._control = None
        self._stats_pub = None
        self._token = None
        self._actor_tokens = None
        self.stop_requested = threading.Event()
        stats = buffer.stats()
        self._window = _RateWindow(time.monotonic(), stats.inserted, stats.sampled)
        self.insert_rate = 0.0
        self.sample_rate = 0.0

    # ---- lifecycle ---------------------------------------------------------------------
    def start(self, insert_session: zenoh.Session | None = None) -> None:
        """Declare the queryables, subscriptions and token, and start the workers; `insert_session` (the
        replay's insert network, `common.transport.open_insert_session`) serves `replay/insert` too."""
        rc = self.config.replay
        self._actor_tokens = self.session.liveliness().declare_subscriber(
            self.keys.alive_of("actor"), self._on_actor_token, history=True)  # before chunks are served
        insert_q = self.session.declare_queryable(self.keys.replay_insert, zenoh.handlers.FifoChannel(rc.insert_queue))
        sample_q = self.session.declare_queryable(self.keys.replay_sample, zenoh.handlers.FifoChannel(rc.sample_queue))
        self._control = self.session.declare_subscriber(self.keys.control, zenoh.handlers.RingChannel(4))
        self._stats_pub = self.session.declare_publisher(self.keys.replay_stats,
                                                         congestion_control=zenoh.CongestionControl.DROP)
        # before the token: a learner that sees the token reaches the subscriber
        updates = (self.session.declare_subscriber(self.keys.replay_priorities,
                                                   zenoh.handlers.RingChannel(PRIORITY_QUEUE))
                   if rc.prioritized else None)
        self._token = self.session.liveliness().declare_token(self.keys.alive("replay", "0", str(self.session.zid())))
        served = [("replay-insert", insert_q, self.insert_payload), ("replay-sample", sample_q, self.sample_payload)]
        if insert_session is not None:
            served.append(("replay-insert-direct", insert_session.declare_queryable(
                self.keys.replay_insert, zenoh.handlers.FifoChannel(rc.insert_queue)), self.insert_payload))
        for name, queue, answer in served:
            t = threading.Thread(target=self._serve, args=(queue, answer), name=name, daemon=True)
            t.start()
            self._threads.append(t)
        if updates is not None:
            t = threading.Thread(target=self._serve_priorities, args=(updates,), name="replay-priorities", daemon=True)
            t.start()
            self._threads.append(t)

    def run(self, stop_event: threading.Event) -> None:
        """Publish stats and log progress until `stop_event` is set or a control stop arrives."""
        next_stats = time.monotonic()
        next_log = time.monotonic() + self.log_period_s
        while not stop_event.is_set():
            if self._poll_control():
                self.stop_requested.set()
                break
            now = time.monotonic()
            if now >= next_stats:
                self.publish_stats()
                next_stats = now + self.stats_period_s
            if now >= next_log:
                self.log_progress()
                next_log = now + self.log_period_s
            stop_event.wait(min(0.1, max(0.0, min(next_stats, next_log) - time.monotonic())))

    def join(self, timeout: float = 10.0) -> None:
        """Wait for the worker threads (they end once the session is closed)."""
        for t in self._threads:
            t.join(timeout)
            if t.is_alive():
                log.error("replay worker %s did not stop within %.0f s", t.name, timeout)

    def _serve(self, queue, answer) -> None:
        """Answer each query of `queue` with `answer(its payload)`, encoded, until the session closes."""
        while True:
            try:
                query = queue.recv()
            except Exception:  # "channel is empty and closed": the session was closed
                return
            try:
                with query:
                    try:
                        message = answer(_payload(query))
                    except Unanswered as e:
                        query.reply_err(str(e).encode())
                        continue
                    query.reply(query.key_expr, encode(message, self.run_id))
            except Exception as e:  # a reply to a vanished querier, a closed session, a bug: keep serving
                log.debug("replay query failed: %s", e)

    # ---- inserting ---------------------------------------------------------------------
    def _on_actor_token(self, sample: zenoh.Sample) -> None:
        """A liveliness callback: an actor token appeared (announce) or vanished (retire)."""
        token = self.keys.parse_alive(str(sample.key_expr))
        if token is None or token[0] != "actor":
            return
        _, actor, zid = token
        if sample.kind != zenoh.SampleKind.PUT:
            self.buffer.retire(actor, zid)
        elif not self.buffer.announce(actor, zid):
            self.rejects.reject("token", "full", f"{actor}/{zid}: {self.buffer.geometry.max_actors} "
                                                 "incarnations are announced already")

    def insert_payload(self, payload: bytes | None) -> Ack:
        """Decode and store one chunk payload; the Ack to send back (never raises on bad input).

        Raises `Unanswered` for a chunk of an unannounced incarnation (its sender retries).
        """
        if payload is None:
            self.rejects.reject("chunk", "empty", "query without payload")
            return Ack("?", 0, "rejected", "empty: query without payload")
        try:
            chunk = decode(payload, Chunk, self.run_id, obs_size=self.obs_size, plausible=self.plausible)
        except WireError as e:
            self.rejects.reject("chunk", e.reason, str(e))
            actor, seq = _claimed_sender(payload)
            return Ack(actor, seq, "rejected", str(e)[:1000])
        try:
            status = self.buffer.insert(chunk)
        except ChunkRejected as e:
            self.rejects.reject("buffer", e.reason, f"{chunk.actor}#{chunk.seq}: {e.detail}")
            if e.reason == "unannounced":
                raise Unanswered(str(e)) from None
            return Ack(chunk.actor, chunk.seq, "rejected", str(e)[:1000])
        if not self.limiter.limit_inserts:
            return Ack(chunk.actor, chunk.seq, status)
        stats = self.buffer.stats()
        hold_s = self.limiter.hold_s(size=stats.size, inserted=stats.inserted, sampled=stats.sampled,
                                     sample_rate=self.sample_rate)
        if hold_s > 0:
            with self._holds_lock:
                self.holds += 1
        return Ack(chunk.actor, chunk.seq, status, hold_s=hold_s)

    # ---- sampling ----------------------------------------------------------------------
    def sample_payload(self, payload: bytes | None) -> Batches:
        """Decode one sample request; "ok" with the batches, or "wait" with a reason."""
        if payload is None:
            self.rejects.reject("sample_request", "empty", "query without payload")
            return Batches(0, "wait", [], "rejected: query without payload")
        try:
            request = decode(payload, SampleRequest, self.run_id)
        except WireError as e:
            self.rejects.reject("sample_request", e.reason, str(e))
            return Batches(0, "wait", [], f"rejected: {str(e)[:900]}")
        n = request.batch_size * request.num_batches
        reply_bytes = n * (2 * self.obs_size * 4 + 32)
        if request.num_batches > self.config.replay.max_batches_per_request or reply_bytes > MAX_MESSAGE_BYTES // 2:
            self.rejects.reject("sample_request", "size", f"{request.num_batches} x {request.batch_size}")
            return Batches(request.request_id, "wait", [],
                           f"rejected: {request.num_batches} batches of {request.batch_size} is too large a reply")
        stats = self.buffer.stats()
        ok, reason = self.limiter.can_sample(n, size=stats.size, inserted=stats.inserted, sampled=stats.sampled)
        if not ok:
            self.waits["min_size" if stats.size < self.limiter.min_size else "ratio"] += 1
            return Batches(request.request_id, "wait", [], reason)
        batches = [self.buffer.sample(request.batch_size, self._rng) for _ in range(request.num_batches)]
        return Batches(request.request_id, "ok", batches)

    # ---- priorities --------------------------------------------------------------------
    def _serve_priorities(self, updates) -> None:
        """Apply each priority update of `updates` until the session closes."""
        while True:
            try:
                sample = updates.recv()
            except Exception:  # "channel is empty and closed": the session was closed
                return
            try:
                self.priorities_payload(sample.payload.to_bytes())
            except Exception as e:  # a bug must not end the worker: keep serving
                log.warning("priority update failed: %s", e)

    def priorities_payload(self, payload: bytes) -> None:
        """Decode and apply one `PriorityUpdate` payload; bad ones are dropped and counted, never raised."""
        try:
            update = decode(payload, PriorityUpdate, self.run_id)
        except WireError as e:
            self.rejects.reject("priorities", e.reason, str(e))
            return
        try:
            self.buffer.update_priorities(update.index, update.priority)
        except PriorityRejected as e:
            self.rejects.reject("priorities", "range", str(e))

    # ---- stats, control ----------------------------------------------------------------
    def replay_stats(self) -> ReplayStats:
        s = self.buffer.stats()
        now = time.monotonic()
        dt = now - self._window.t
        if dt >= 0.5 * self.stats_period_s:
            self.insert_rate = (s.inserted - self._window.inserted) / dt
            self.sample_rate = (s.sampled - self._window.sampled) / dt
            self._window = _RateWindow(now, s.inserted, s.sampled)
        return ReplayStats(size=s.size, inserted=s.inserted, sampled=s.sampled, insert_rate=self.insert_rate,
                           sample_rate=self.sample_rate, duplicates=s.duplicates,
                           rejected=self.total_rejected(), capacity=s.capacity,
                           priorities_applied=s.priorities_applied, priorities_stale=s.priorities_stale,
                           holds=self.holds)

    def total_rejected(self) -> int:
        """Chunks refused by the buffer plus every payload refused by decoding (any key) or as out of
        range (priority updates)."""
        decoded = sum(n for (what, _), n in self.rejects.counts.items() if what != "buffer")
        return self.buffer.stats().rejected + decoded

    def publish_stats(self) -> None:
        try:
            self._stats_pub.put(encode(self.replay_stats(), self.run_id))
        except Exception as e:  # the session is closing
            log.debug("stats put failed: %s", e)

    def log_progress(self) -> None:
        s = self.buffer.stats()
        log.info("replay: size %d/%d, %.0f inserted/s, %.0f sampled/s, %d chunks from %d actor incarnations "
                 "(%d live), %d duplicates, %d rejected (%d unannounced, %d implausible seq), waits %s%s", s.size,
                 s.capacity, self.insert_rate, self.sample_rate, s.inserted_chunks, s.actors, s.live_incarnations,
                 s.duplicates, self.total_rejected(), s.unannounced, s.implausible, dict(self.waits) or "{}",
                 f", priorities {s.priorities_applied} applied, {s.priorities_stale} stale, "
                 f"{self._priority_rejects()} rejected" if self.buffer.priorities is not None else "")
        if self.limiter.limit_inserts:
            log.info("replay: %d acks held their actor back (sample-to-insert ratio %g)", self.holds,
                     s.sampled / max(1, s.inserted))

    def _priority_rejects(self) -> int:
        return sum(n for (what, _), n in self.rejects.counts.items() if what == "priorities")

    def _poll_control(self) -> bool:
        while True:
            try:
                sample = self._control.try_recv()
            except Exception:
                return False
            if sample is None:
                return False
            try:
                message = decode(sample.payload.to_bytes(), Control, self.run_id)
            except WireError as e:
                self.rejects.reject("control", e.reason, str(e))
                continue
            if message.command == "stop":
                log.info("replay: stop requested on %s", self.keys.control)
                return True


def _claimed_sender(payload: bytes) -> tuple[str, int]:
    """(actor, seq) as a rejected chunk claims them, so its sender can match the ack; ("?", 0) if unreadable."""
    try:
        m = msgspec.msgpack.decode(payload)
        actor, seq = m["actor"], m["seq"]
        if type(actor) is str and 0 < len(actor) <= MAX_ID_CHARS and type(seq) is int and 0 <= seq < 2**63:
            return actor, seq
    except Exception:  # anything at all: this is only a courtesy to the sender
        pass
    return "?", 0


def _payload(query: zenoh.Query) -> bytes | None:
    payload = query.payload
    return None if payload is None else payload.to_bytes()


def serve(config: Config, storage_dir: str | Path, stop_event: threading.Event, *,
          listen: list[str] | None = None, connect: list[str] | None = None,
          ready: threading.Event | None = None, log_period_s: float = 5.0) -> dict:
    """Run the replay service until `stop_event` (or a control stop); returns final counters.

    Opens (or creates) the storage, opens a zenoh session, serves, and on every exit path closes
    the session, joins the workers and closes the buffer. `ready` is set once queries are served.
    """
    if not config.zenoh.run_id:
        raise ConfigError("the replay service needs a run id (--run-id or zenoh.run_id)")
    buffer = open_buffer(config, storage_dir)
    stats = buffer.stats()
    log.info("replay: storage %s, %d/%d transitions, %d chunks from %d actors (%.0f bytes per transition)",
             storage_dir, stats.size, stats.capacity, stats.inserted_chunks, stats.actors,
             buffer.geometry.bytes_per_transition())
    session = insert_session = None
    service = None
    try:
        session = open_run_session(config.zenoh, "replay", listen=listen, connect=connect)
        endpoint = config.replay.insert_endpoint
        if config.zenoh.auth and endpoint:
            insert_session = open_insert_session(config.zenoh, "replay", endpoint, zid=str(session.zid()))
            log.info("replay: chunks straight from the actors on %s", endpoint)
        service = ReplayService(config, buffer, session, log_period_s=log_period_s)
        service.start(insert_session)
        if ready is not None:
            ready.set()
        service.run(stop_event)
    finally:
        close_session(insert_session)
        close_session(session)
        if service is not None:
            service.join()
        final = buffer.stats()
        rejected = service.total_rejected() if service else final.rejected
        buffer.close()
    log.info("replay: stopped with %d transitions (%d chunks stored, %d duplicates, %d rejected)",
             final.size, final.inserted_chunks, final.duplicates, rejected)
    return {"size": final.size, "inserted_chunks": final.inserted_chunks, "duplicates": final.duplicates,
            "rejects": dict(service.rejects.counts) if service else {}}
