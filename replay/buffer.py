"""The replay buffer: preallocated, memory-mapped, FIFO, each observation stored once.

Layout
------
A chunk from an actor (`common.wire.Chunk`, format in common/wire.py) is one env's contiguous
segment of M observations and K transitions. The buffer keeps

* an observation ring of `obs_capacity = ceil(obs_capacity_factor * capacity)` rows of D values
  (float32 or float16, `replay.obs_dtype`), where each chunk's M rows are written once;
* a transition ring of `capacity` slots: obs slot, next-obs slot (int32 indices into the
  observation ring), action (int32), reward and discount (float32, as in the chunk);
* a chunk table (`capacity // 8 + 16` rows): actor, seq, weights version and where the chunk's
  transitions and observations start in the two rings, as monotonically increasing write positions.

Eviction is FIFO by whole chunks: inserting a chunk first drops the oldest chunks while their
observations would be overwritten by the new rows (`chunk.obs_start < obs_end + M - obs_capacity`),
while their transitions would be overwritten, or while the chunk table is full. Because positions
only grow (a slot is `position % ring size`), a live transition never points at a stale row.

Bytes per transition (defaults: factor 1.1, float32, chunks of 64)
----------------------------------------------------------------------
    observations  1.1 * D * 4      D=362: 1592.8 B    D=366: 1610.4 B
    transition    4+4+4+4+4 = 20 B
    chunk table   48 B / 8         = 6 B (worst case; with 64-transition chunks it is 0.75 B used)
    total                          D=362: ~1619 B     D=366: ~1636 B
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

Chunks reach the buffer decoded by `common.wire.decode`, which validated their shapes, ranges and
finiteness; the buffer only checks what is about storage (the chunk fits the rings and the dedup
table, its observations have the stored width and fit the storage dtype).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.wire import Batch, Chunk
from replay.dedup import ACTOR_NAME_BYTES, ActorDedup, DedupTable
from replay.storage import Geometry, Header, ReplayStorageError, StorageFiles

__all__ = ["BufferStats", "ChunkRejected", "Geometry", "ReplayBuffer", "ReplayStorageError"]


class ChunkRejected(ValueError):
    """A chunk that cannot be stored; `reason` says why (counted in `rejected`)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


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
    rejected: int  # chunks refused as invalid
    actors: int
    window_slides: int


class ReplayBuffer:
    """FIFO replay of n-step transitions in memory-mapped files; thread-safe.

    Create with `ReplayBuffer.create(dir, geometry)` or `ReplayBuffer.open_or_create(...)`,
    reopen with `ReplayBuffer.open(dir)`. `insert(chunk)` returns "stored" or "duplicate" (raises
    `ChunkRejected` for chunks that do not fit); `sample(batch_size, rng)` returns a
    `common.wire.Batch` drawn uniformly over live transitions.
    """

    def __init__(self, directory: Path, geometry: Geometry, *, fresh: bool, fsync: bool = False):
        self.directory = Path(directory)
        self.geometry = geometry
        self._lock = threading.Lock()
        self._files = f = StorageFiles(self.directory, geometry, fresh=fresh, fsync=fsync)
        if fresh:
            self._h = Header()
            f.write_header(self._h)
            f.write_header(self._h)  # both slots valid from the start
        else:
            self._h = f.read_header()
        self._dedup = DedupTable(f.actors, self._h.num_actors, self._h.gen)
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
    def insert(self, chunk: Chunk) -> str:
        """Store a decoded chunk: "stored", or "duplicate" if (actor, seq) is already stored.

        Raises `ChunkRejected` (and counts it) when the chunk does not fit this buffer.
        Returns only after data and header are written, so the caller may acknowledge.
        """
        with self._lock:
            try:
                self._check_fits(chunk)
            except ChunkRejected:
                self._h.rejected += 1
                raise
            dedup = self._dedup.get(chunk.actor)
            if dedup is not None and dedup.contains(chunk.seq):
                self._h.duplicates += 1
                return "duplicate"
            if dedup is None:
                if self._h.num_actors >= self.geometry.max_actors:
                    self._h.rejected += 1
                    raise ChunkRejected(f"dedup table full ({self.geometry.max_actors} actors)")
                dedup = self._dedup.register(chunk.actor, self._h.num_actors)
                self._h.num_actors += 1  # committed together with this actor's first chunk
            self._store(chunk, dedup)
            return "stored"

    def _check_fits(self, chunk: Chunk) -> None:
        g = self.geometry
        m, d = chunk.obs.shape
        k = len(chunk.action)
        if len(chunk.actor.encode()) > ACTOR_NAME_BYTES:
            raise ChunkRejected(f"actor id longer than {ACTOR_NAME_BYTES} bytes")
        if d != g.obs_size:
            raise ChunkRejected(f"obs shape {chunk.obs.shape} does not match observation size {g.obs_size}")
        if k > g.capacity or m > g.obs_capacity:
            raise ChunkRejected(f"chunk of {k} transitions / {m} observations exceeds the buffer")
        if g.obs_dtype == "float16" and np.abs(chunk.obs).max() > np.finfo(np.float16).max:
            raise ChunkRejected("observation values beyond the float16 storage range")

    def _store(self, chunk: Chunk, dedup: ActorDedup) -> None:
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
        if evicted or h.c_start == h.c_end:
            h.t_start = int(f.chunks[h.c_start % g.chunk_capacity]["t_start"]) if h.c_start < h.c_end else h.t_end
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
        row = f.chunks[h.c_end % g.chunk_capacity]
        row["actor"], row["t_count"], row["o_count"] = dedup.index, k, m
        row["seq"], row["t_start"], row["o_start"] = chunk.seq, h.t_end, h.obs_end
        row["weights_version"] = chunk.weights_version
        # 3. this actor's dedup record, stamped with the generation about to be committed
        if self._dedup.record(dedup, chunk.seq, h.gen + 1):
            h.window_slides += 1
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
        """`batch_size` transitions drawn uniformly with replacement from the live ones.

        Raises ValueError when the buffer is empty.
        """
        with self._lock:
            g, h, f = self.geometry, self._h, self._files
            if h.t_end <= h.t_start:
                raise ValueError("the replay buffer is empty")
            slots = rng.integers(h.t_start, h.t_end, size=batch_size, dtype=np.int64) % g.capacity
            batch = Batch(
                obs=np.asarray(f.obs[f.obs_slot[slots]], dtype=np.float32),
                action=f.action[slots].astype(np.int64),
                reward=np.array(f.reward[slots]),
                discount=np.array(f.discount[slots]),
                next_obs=np.asarray(f.obs[f.next_slot[slots]], dtype=np.float32),
            )
            h.sampled += batch_size
            return batch

    # ---- inspection --------------------------------------------------------------------
    def __len__(self) -> int:
        return self._h.t_end - self._h.t_start

    def stats(self) -> BufferStats:
        h = self._h
        return BufferStats(size=h.t_end - h.t_start, capacity=self.geometry.capacity, chunks=h.c_end - h.c_start,
                           inserted=h.inserted, inserted_chunks=h.inserted_chunks, sampled=h.sampled,
                           duplicates=h.duplicates, rejected=h.rejected, actors=h.num_actors,
                           window_slides=h.window_slides)

    def contains(self, actor: str, seq: int) -> bool:
        """Whether (actor, seq) was ever stored (it may have been evicted since)."""
        with self._lock:
            dedup = self._dedup.get(actor)
            return dedup is not None and dedup.contains(seq)

    def live_chunks(self) -> list[tuple[str, int]]:
        """(actor, seq) of every chunk now in the buffer, oldest first (duplicates would repeat)."""
        with self._lock:
            names = self._dedup.names()
            g, h = self.geometry, self._h
            rows = self._files.chunks[_ring_slots(h.c_start, h.c_end - h.c_start, g.chunk_capacity)]
            return [(names[int(a)], int(s)) for a, s in zip(rows["actor"], rows["seq"], strict=True)]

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


def _ring_slots(start: int, count: int, size: int) -> np.ndarray | slice:
    """Slots of positions start..start+count in a ring of `size`: a slice unless it wraps."""
    first = start % size
    if first + count <= size:
        return slice(first, first + count)
    return np.arange(start, start + count, dtype=np.int64) % size
