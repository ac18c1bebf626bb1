"""The replay buffer: preallocated, memory-mapped, FIFO, each observation stored once.

Layout
------
A chunk from an actor (`common.wire.Chunk`, format in common/wire.py) is one env's contiguous
segment of M observations and K transitions. The buffer keeps

* an observation ring of `obs_capacity = ceil(obs_capacity_factor * capacity)` rows of D values
  (float32 or float16, `replay.obs_dtype`), where each chunk's M rows are written once;
* a transition ring of `capacity` slots: obs slot, next-obs slot (int32 indices into the
  observation ring), action (int32), reward and discount (float32, as in the chunk) and the last
  known absolute TD error (float32, NaN: none known; the chunk's, then the learner's);
* a chunk table (`capacity // 8 + 16` rows): actor, seq, weights version and where the chunk's
  transitions and observations start in the two rings, as monotonically increasing write positions.

Eviction is FIFO by whole chunks: inserting a chunk first drops the oldest chunks while their
observations would be overwritten by the new rows (`chunk.obs_start < obs_end + M - obs_capacity`),
while their transitions would be overwritten, or while the chunk table is full. Because positions
only grow (a slot is `position % ring size`), a live transition never points at a stale row.

Bytes per transition (defaults: factor 1.1, float32, chunks of 64)
----------------------------------------------------------------------
    observations  1.1 * D * 4      D=362: 1592.8 B    D=366: 1610.4 B
    transition    4+4+4+4+4+4 = 24 B
    chunk table   48 B / 8         = 6 B (worst case; with 64-transition chunks it is 0.75 B used)
    total                          D=362: ~1623 B     D=366: ~1640 B
So 10^6 transitions take about 1.62 GB on disk (float16 observations: about 0.82 GB), against
2.9 GB if s and s' were both stored per transition.

Persistence
-----------
The files and their crash-safe header are `replay.storage`'s; dedup is `replay.dedup`'s. An insert
writes, in this order: (if it evicts) a header committing the eviction, then the observations,
transitions and chunk row, then the actor's dedup record, then the header that commits the chunk.
Only then is the chunk acknowledged. A process killed at any point therefore reopens to a state
that holds every acknowledged chunk exactly once (the page cache keeps memory-mapped writes when the
process dies). It does not survive a power loss or kernel crash unless `fsync=True` (msync of data
and header on every insert, much slower).

Prioritized replay
------------------
With `priorities` (`replay.prioritized`; replay/priorities.py) a `SumTree` over the transition slots
holds (|TD| + eps)^alpha of every live transition (0 for every other slot): a chunk's transitions
get the actor's |TD| (or, where it sent none, the largest |TD| seen, as Schaul et al. do for new
transitions), evicted ones 0. `sample` draws by it and fills each batch's `weight` with the
importance-sampling weights, beta annealed by the `sampled` counter (persisted in the header, so a
restarted replay carries on where it was). Every batch names its transitions by insert position
(`index`; slot = position % capacity): `update_priorities` applies the learner's new |TD| to those
still live and drops, counting them, those whose slot was overwritten since (position below
`t_start`). The sum tree lives in memory; on reopening it is rebuilt from `priority.bin`. Without
`priorities` the sampling is uniform (weights 1), the chunk's priorities are still kept in
`priority.bin` and nothing else reads them.

Chunks reach the buffer decoded by `common.wire.decode`, which validated their shapes, ranges and
finiteness; the buffer checks what is about storage and dedup (`replay.dedup`): the chunk's
incarnation is announced (`announce`, from the actor's liveliness token; `retire` when it vanishes),
its seq is plausible for that incarnation's window, it fits the rings and the dedup table, its
observations have the stored width and fit the storage dtype.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.wire import Batch, Chunk
from replay.dedup import ACTOR_NAME_BYTES, DEDUP_WINDOW, INCARNATION_BYTES, DedupTable, Identity, IncarnationDedup
from replay.priorities import PrioritySettings, SumTree, importance_weights
from replay.storage import Geometry, Header, ReplayStorageError, StorageFiles, upgrade_storage

__all__ = ["BufferStats", "ChunkRejected", "Geometry", "PriorityRejected", "ReplayBuffer", "ReplayStorageError"]

INITIAL_MAX_TD = 1.0  # the |TD| a transition without one gets before any is known


class ChunkRejected(ValueError):
    """A chunk that is not stored (counted in `rejected`): `reason` is one word, "unannounced" (no
    live token names its incarnation), "seq" (implausible for the incarnation's window), "full" (no
    dedup row free) or "fit" (does not fit this storage); `detail` says more."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


class PriorityRejected(ValueError):
    """A priority update that names a position never inserted (at or beyond the newest): nothing of it is
    applied (counted in `priority_rejected`)."""


@dataclass
class BufferStats:
    """Counters of the buffer (rates are the service's business)."""

    size: int  # live transitions
    capacity: int
    chunks: int  # live chunks
    inserted: int  # transitions stored since the storage was created
    inserted_chunks: int
    sampled: int  # transitions sampled
    duplicates: int  # chunks refused as already stored
    rejected: int  # chunks refused (any reason)
    unannounced: int  # of those, chunks of an incarnation without a live token
    implausible: int  # of those, chunks whose seq lies outside their incarnation's window
    actors: int  # dedup rows in use (incarnations)
    live_incarnations: int  # incarnations announced now
    # prioritized replay, since the buffer was opened (not persisted)
    priorities_applied: int = 0  # priorities from the learner applied
    priorities_stale: int = 0  # dropped: the transition was overwritten since it was sampled
    priority_rejected: int = 0  # updates refused whole (`PriorityRejected`)


class ReplayBuffer:
    """FIFO replay of n-step transitions in memory-mapped files; thread-safe.

    Create with `ReplayBuffer.create(dir, geometry)` or `ReplayBuffer.open_or_create(...)`,
    reopen with `ReplayBuffer.open(dir)`. `announce(actor, incarnation)` admits an incarnation's
    chunks, `retire` ends that; `insert(chunk)` returns "stored" or "duplicate" (raises
    `ChunkRejected` for chunks it refuses); `sample(batch_size, rng)` returns a `common.wire.Batch`
    drawn uniformly over live transitions, or by priority with `priorities`; `update_priorities` takes
    the learner's new |TD|. `max_seq_ahead` is how far above an incarnation's highest stored seq a
    chunk may be (the actors' `max_unacked_chunks`; at most the dedup window).
    """

    def __init__(self, directory: Path, geometry: Geometry, *, fresh: bool, fsync: bool = False,
                 max_seq_ahead: int = DEDUP_WINDOW, priorities: PrioritySettings | None = None):
        if not 1 <= max_seq_ahead <= DEDUP_WINDOW:
            raise ReplayStorageError(f"max_seq_ahead must be in 1..{DEDUP_WINDOW}, got {max_seq_ahead}")
        self.directory = Path(directory)
        self.geometry = geometry
        self.max_seq_ahead = max_seq_ahead
        self._lock = threading.Lock()
        self._files = f = StorageFiles(self.directory, geometry, fresh=fresh, fsync=fsync)
        if fresh:
            self._h = Header()
            f.write_header(self._h)
            f.write_header(self._h)  # both slots valid from the start
        else:
            self._h = f.read_header()
        h, g = self._h, geometry
        self._dedup = DedupTable(f.actors, h.num_actors, h.gen,
                                 f.chunks[_ring_slots(h.c_start, h.c_end - h.c_start, g.chunk_capacity)]["actor"],
                                 h.c_start)
        self.priorities = priorities
        self._tree: SumTree | None = None
        self._max_td = INITIAL_MAX_TD
        self._applied = self._stale = self._priority_rejected = 0
        if priorities is not None:
            self._tree = SumTree(g.capacity)
            self._rebuild_tree()
        self._closed = False

    @property
    def fsync(self) -> bool:
        return self._files.fsync

    # ---- construction ------------------------------------------------------------------
    @classmethod
    def create(cls, directory: str | Path, geometry: Geometry, **options) -> ReplayBuffer:
        """New storage in `directory` (must not already hold a buffer)."""
        d = Path(directory)
        if (d / "meta.json").exists():
            raise ReplayStorageError(f"{d} already holds a replay buffer; open it instead")
        try:
            d.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ReplayStorageError(f"cannot make the replay storage folder {d}: {e.strerror or e}") from None
        buffer = cls(d, geometry, fresh=True, **options)
        geometry.write_meta(d)  # meta.json last: its presence means complete storage
        return buffer

    @classmethod
    def open(cls, directory: str | Path, expected: Geometry | None = None, **options) -> ReplayBuffer:
        """Reopen existing storage and carry on; `expected` (if given) must match its geometry."""
        d = Path(directory)
        upgrade_storage(d)  # storage of the version before (no priorities) gains them, none known
        geometry = Geometry.read_meta(d)
        if expected is not None and expected != geometry:
            diff = ", ".join(f"{k}: stored {v} vs requested {expected.__dict__[k]}"
                             for k, v in geometry.__dict__.items() if expected.__dict__[k] != v)
            raise ReplayStorageError(f"replay storage {d} has another geometry ({diff}); "
                                     "use another storage_dir or the stored settings")
        try:
            return cls(d, geometry, fresh=False, **options)
        except (OSError, ValueError) as e:
            raise ReplayStorageError(f"{d}: cannot map storage files: {e}") from None

    @classmethod
    def open_or_create(cls, directory: str | Path, geometry: Geometry, **options) -> ReplayBuffer:
        if (Path(directory) / "meta.json").exists():
            return cls.open(directory, geometry, **options)
        return cls.create(directory, geometry, **options)

    def close(self) -> None:
        """Write the header (with the latest counters) and unmap the files."""
        with self._lock:
            if self._closed:
                return
            self._files.write_header(self._h)
            self._files.flush()
            self._closed = True

    def __enter__(self) -> ReplayBuffer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- inserting ---------------------------------------------------------------------
    def announce(self, actor: str, incarnation: str) -> bool:
        """A live token names this incarnation: take its chunks. False (ignored) when
        `geometry.max_actors` incarnations are announced already."""
        with self._lock:
            return self._dedup.announce((actor, incarnation))

    def retire(self, actor: str, incarnation: str) -> None:
        """The incarnation's token vanished: refuse its chunks from now on ("unannounced")."""
        with self._lock:
            self._dedup.retire((actor, incarnation))

    def insert(self, chunk: Chunk) -> str:
        """Store a decoded chunk: "stored", or "duplicate" if (actor, incarnation, seq) is already stored.

        Raises `ChunkRejected` (and counts it) for a chunk it refuses (see there).
        Returns only after data and header are written, so the caller may acknowledge.
        """
        with self._lock:
            try:
                dedup = self._admit(chunk)
            except ChunkRejected as e:
                self._h.rejected += 1
                self._h.unannounced += e.reason == "unannounced"
                self._h.implausible += e.reason == "seq"
                raise
            if dedup is None:
                self._h.duplicates += 1
                return "duplicate"
            self._store(chunk, dedup)
            return "stored"

    def _admit(self, chunk: Chunk) -> IncarnationDedup | None:
        """The dedup state to store `chunk` under, None for a duplicate; raises `ChunkRejected`."""
        identity: Identity = (chunk.actor, chunk.incarnation)
        if not self._dedup.is_live(identity):
            raise ChunkRejected("unannounced", f"no live token announces {chunk.actor} incarnation "
                                               f"{chunk.incarnation[:40]!r}")
        self._check_fits(chunk)
        dedup = self._dedup.get(identity)
        window = dedup if dedup is not None else IncarnationDedup(-1)  # nothing stored yet
        verdict = window.verdict(chunk.seq, self.max_seq_ahead)
        if verdict in ("ahead", "behind"):
            where = "too far ahead of" if verdict == "ahead" else "below"
            raise ChunkRejected("seq", f"{chunk.actor} seq {chunk.seq} is {where} its window "
                                       f"(highest stored {window.top}, at most {self.max_seq_ahead} ahead)")
        if verdict == "duplicate":
            return None
        if dedup is None:
            dedup = self._dedup.register(identity, self._h.num_actors, self._h.c_start)
            if dedup is None:
                raise ChunkRejected("full", f"dedup table full ({self.geometry.max_actors} incarnations "
                                            "live or with chunks in the buffer)")
            self._h.num_actors = max(self._h.num_actors, dedup.index + 1)  # committed with this chunk
        return dedup

    def _check_fits(self, chunk: Chunk) -> None:
        g = self.geometry
        m, d = chunk.obs.shape
        k = len(chunk.action)
        if len(chunk.actor.encode()) > ACTOR_NAME_BYTES:
            raise ChunkRejected("fit", f"actor id longer than {ACTOR_NAME_BYTES} bytes")
        if len(chunk.incarnation.encode()) > INCARNATION_BYTES:
            raise ChunkRejected("fit", f"incarnation longer than {INCARNATION_BYTES} bytes")
        if d != g.obs_size:
            raise ChunkRejected("fit", f"obs shape {chunk.obs.shape} does not match observation size {g.obs_size}")
        if k > g.capacity or m > g.obs_capacity:
            raise ChunkRejected("fit", f"chunk of {k} transitions / {m} observations exceeds the buffer")
        if g.obs_dtype == "float16" and np.abs(chunk.obs).max() > np.finfo(np.float16).max:
            raise ChunkRejected("fit", "observation values beyond the float16 storage range")

    def _store(self, chunk: Chunk, dedup: IncarnationDedup) -> None:
        g, h, f = self.geometry, self._h, self._files
        m, k = chunk.obs.shape[0], len(chunk.action)
        # 1. evict whole chunks whose rows the new chunk would overwrite; commit that first
        evicted = 0
        while h.c_start < h.c_end:
            oldest = f.chunks[h.c_start % g.chunk_capacity]
            if (int(oldest["o_start"]) < h.obs_end + m - g.obs_capacity
                    or int(oldest["t_start"]) < h.t_end + k - g.capacity
                    or h.c_end + 1 - h.c_start > g.chunk_capacity):
                h.c_start += 1
                evicted += int(oldest["t_count"])
            else:
                break
        old_t_start = h.t_start
        if evicted or h.c_start == h.c_end:
            h.t_start = int(f.chunks[h.c_start % g.chunk_capacity]["t_start"]) if h.c_start < h.c_end else h.t_end
        if self._tree is not None and h.t_start > old_t_start:
            gone = h.t_start - old_t_start
            self._tree.update(_positions(old_t_start, gone, g.capacity), np.zeros(gone))
        if evicted:
            self._commit()
        # 2. data
        f.obs[_ring_slots(h.obs_end, m, g.obs_capacity)] = chunk.obs
        t_slots = _ring_slots(h.t_end, k, g.capacity)
        f.obs_slot[t_slots] = (h.obs_end + chunk.obs_index.astype(np.int64)) % g.obs_capacity
        f.next_slot[t_slots] = (h.obs_end + chunk.next_obs_index.astype(np.int64)) % g.obs_capacity
        f.action[t_slots] = chunk.action
        f.reward[t_slots] = chunk.reward
        f.discount[t_slots] = chunk.discount
        f.priority[t_slots] = chunk.priority if len(chunk.priority) else np.nan
        if self._tree is not None:
            self._tree.update(_positions(h.t_end, k, g.capacity), self._initial_weights(chunk.priority, k))
        row = f.chunks[h.c_end % g.chunk_capacity]
        row["actor"], row["t_count"], row["o_count"] = dedup.index, k, m
        row["seq"], row["t_start"], row["o_start"] = chunk.seq, h.t_end, h.obs_end
        row["weights_version"] = chunk.weights_version
        # 3. this incarnation's dedup record, stamped with the generation about to be committed
        self._dedup.record(dedup, chunk.seq, h.gen + 1, h.c_end)
        # 4. commit
        h.t_end += k
        h.obs_end += m
        h.c_end += 1
        if h.c_start == h.c_end - 1:
            h.t_start = h.t_end - k
        h.inserted += k
        h.inserted_chunks += 1
        self._commit()

    def _commit(self) -> None:
        self._files.commit(self._h)

    # ---- sampling ----------------------------------------------------------------------
    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        """`batch_size` transitions drawn with replacement from the live ones: uniformly (weights 1), or
        with `priorities` in proportion to (|TD| + eps)^alpha, with importance-sampling weights.

        Raises ValueError when the buffer is empty.
        """
        with self._lock:
            g, h, f = self.geometry, self._h, self._files
            if h.t_end <= h.t_start:
                raise ValueError("the replay buffer is empty")
            if self._tree is None:
                positions = rng.integers(h.t_start, h.t_end, size=batch_size, dtype=np.int64)
                slots = positions % g.capacity
                weight = np.ones(batch_size, dtype=np.float32)
            else:
                slots = self._tree.sample(batch_size, rng)
                positions = h.t_start + (slots - h.t_start) % g.capacity
                size = h.t_end - h.t_start
                probabilities = self._tree.get(slots) / self._tree.total
                weight = importance_weights(probabilities, size, self.priorities.beta(h.sampled))
            batch = Batch(
                obs=np.asarray(f.obs[f.obs_slot[slots]], dtype=np.float32),
                action=f.action[slots].astype(np.int64),
                reward=np.array(f.reward[slots]),
                discount=np.array(f.discount[slots]),
                next_obs=np.asarray(f.obs[f.next_slot[slots]], dtype=np.float32),
                index=positions,
                weight=weight,
            )
            h.sampled += batch_size
            return batch

    # ---- priorities --------------------------------------------------------------------
    def update_priorities(self, index: np.ndarray, td: np.ndarray) -> tuple[int, int]:
        """The learner's new |TD| `td` of the transitions at insert positions `index` (a decoded
        `PriorityUpdate`); returns (applied, stale): those overwritten since they were sampled are dropped.

        Raises `PriorityRejected` (nothing applied) for a position at or beyond the newest inserted one,
        ValueError when the buffer has no priorities.
        """
        if self._tree is None:
            raise ValueError("this replay buffer samples uniformly: it takes no priorities")
        index = np.asarray(index, dtype=np.int64)
        td = np.asarray(td, dtype=np.float64)
        with self._lock:
            g, h = self.geometry, self._h
            if index.shape != td.shape or index.ndim != 1:
                self._priority_rejected += 1
                raise PriorityRejected(f"{index.shape} positions for {td.shape} priorities")
            if index.size and index.max() >= h.t_end:
                self._priority_rejected += 1
                raise PriorityRejected(f"position {int(index.max())} was never inserted (newest {h.t_end - 1})")
            live = index >= h.t_start
            slots = index[live] % g.capacity
            self._files.priority[slots] = td[live]
            self._tree.update(slots, self.priorities.weight(td[live]))
            if live.any():
                self._max_td = max(self._max_td, float(td[live].max()))
            applied, stale = int(live.sum()), int(index.size - live.sum())
            self._applied += applied
            self._stale += stale
            return applied, stale

    def _initial_weights(self, priority: np.ndarray, k: int) -> np.ndarray:
        """Sum-tree weights of a new chunk's k transitions: its priorities, or the largest |TD| known."""
        if len(priority):
            self._max_td = max(self._max_td, float(priority.max()))
            return self.priorities.weight(priority)
        return np.full(k, self.priorities.weight(self._max_td))

    def _rebuild_tree(self) -> None:
        """The sum tree from `priority.bin`: live transitions by their |TD| (none known: the largest known)."""
        g, h, f = self.geometry, self._h, self._files
        td = np.array(f.priority, dtype=np.float64)
        live = np.zeros(g.capacity, dtype=bool)
        live[_ring_slots(h.t_start, h.t_end - h.t_start, g.capacity)] = True
        known = live & np.isfinite(td)
        if known.any():
            self._max_td = max(INITIAL_MAX_TD, float(td[known].max()))
        td[live & ~known] = self._max_td
        weights = np.zeros(g.capacity, dtype=np.float64)
        weights[live] = self.priorities.weight(td[live])
        self._tree.set_all(weights)

    # ---- inspection --------------------------------------------------------------------
    def __len__(self) -> int:
        return self._h.t_end - self._h.t_start

    def stats(self) -> BufferStats:
        h = self._h
        return BufferStats(size=h.t_end - h.t_start, capacity=self.geometry.capacity, chunks=h.c_end - h.c_start,
                           inserted=h.inserted, inserted_chunks=h.inserted_chunks, sampled=h.sampled,
                           duplicates=h.duplicates, rejected=h.rejected, unannounced=h.unannounced,
                           implausible=h.implausible, actors=h.num_actors, live_incarnations=self._dedup.live_count,
                           priorities_applied=self._applied, priorities_stale=self._stale,
                           priority_rejected=self._priority_rejected)

    def contains(self, actor: str, incarnation: str, seq: int) -> bool:
        """Whether (actor, incarnation, seq) is marked stored in its window (it may have been evicted since)."""
        with self._lock:
            dedup = self._dedup.get((actor, incarnation))
            return dedup is not None and dedup.verdict(seq, 0) == "duplicate"

    def live_chunks(self) -> list[tuple[str, str, int]]:
        """(actor, incarnation, seq) of every chunk now in the buffer, oldest first (duplicates would repeat)."""
        with self._lock:
            ids = self._dedup.identities()
            g, h = self.geometry, self._h
            rows = self._files.chunks[_ring_slots(h.c_start, h.c_end - h.c_start, g.chunk_capacity)]
            return [(*ids[int(a)], int(s)) for a, s in zip(rows["actor"], rows["seq"], strict=True)]

    def live_transitions(self) -> dict[str, np.ndarray]:
        """Copies of every live transition (obs and next_obs gathered); for tests and tools."""
        with self._lock:
            g, h, f = self.geometry, self._h, self._files
            slots = _ring_slots(h.t_start, h.t_end - h.t_start, g.capacity)
            return {
                "obs": np.asarray(f.obs[f.obs_slot[slots]], dtype=np.float32),
                "next_obs": np.asarray(f.obs[f.next_slot[slots]], dtype=np.float32),
                "action": np.array(f.action[slots]),
                "reward": np.array(f.reward[slots]),
                "discount": np.array(f.discount[slots]),
            }

    def live_priorities(self) -> np.ndarray:
        """A copy of every live transition's last known |TD| (NaN: none known), oldest first; for tests."""
        with self._lock:
            h = self._h
            return np.array(self._files.priority[_ring_slots(h.t_start, h.t_end - h.t_start, self.geometry.capacity)])


def _positions(start: int, count: int, size: int) -> np.ndarray:
    """Slots of positions start..start+count in a ring of `size`, as an array."""
    return np.arange(start, start + count, dtype=np.int64) % size


def _ring_slots(start: int, count: int, size: int) -> np.ndarray | slice:
    """Slots of positions start..start+count in a ring of `size`: a slice unless it wraps."""
    first = start % size
    if first + count <= size:
        return slice(first, first + count)
    return np.arange(start, start + count, dtype=np.int64) % size
