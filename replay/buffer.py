"""The replay buffer: preallocated, memory-mapped, FIFO, each observation stored once.

Layout
------
A chunk from an actor (`common.wire.Chunk`, where its fields are declared) holds M observations and
K transitions that point into those M rows (M is about K + n). The buffer keeps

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

Persistence (issue 6)
---------------------
Every array is an `np.memmap` of a file in `storage_dir`; unwritten slots hold sentinels (NaN
observations, rewards and discounts, -1 indices and actions) so tests catch reads of unwritten slots.
A small header (positions, counters, number of actors) sits in two alternating fixed-size slots,
each with a generation number and a CRC32; reopening takes the valid slot with the highest
generation. An insert writes, in this order: (if it evicts) a header committing the eviction, then
the observations, transitions and chunk row, then the actor's dedup record, then the header that
commits the chunk. Only then is the chunk acknowledged. A process killed at any point therefore
reopens to a state that holds every acknowledged chunk exactly once (the page cache keeps memory-
mapped writes when the process dies). It does not survive a power loss or kernel crash unless
`fsync=True` (msync of data and header on every insert, much slower).

Dedup: each actor sends seqs 0, 1, 2, ... and may resend. Per actor the buffer keeps `contiguous`
(every seq below it is stored) and a 512-bit window of stored seqs above it, in two alternating
slots stamped with the generation of the commit that wrote them (a slot newer than the committed
header is ignored on reopen). A seq more than 512 ahead slides the window (the gap is treated as
lost for good and counted in `window_slides`): actors hold at most `max_unacked_chunks` in flight.
"""

from __future__ import annotations

import json
import math
import os
import struct
import threading
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.wire import Batch, Chunk

STORAGE_VERSION = 1
DEDUP_WINDOW = 512  # seqs above `contiguous` remembered per actor
_WINDOW_WORDS = DEDUP_WINDOW // 64
ACTOR_NAME_BYTES = 64
OBS_DTYPES = {"float32": np.float32, "float16": np.float16}

_HEADER_MAGIC = b"ARZRPLY1"
# magic, generation, t_start, t_end, obs_end, c_start, c_end, num_actors,
# inserted_chunks, inserted, sampled, duplicates, rejected, window_slides, then crc32
_HEADER = struct.Struct("<8s13q")
_HEADER_SLOT = 128

_CHUNK_DTYPE = np.dtype(
    [("actor", "<i4"), ("t_count", "<i4"), ("o_count", "<i4"), ("_pad", "<i4"),
     ("seq", "<i8"), ("t_start", "<i8"), ("o_start", "<i8"), ("weights_version", "<i8")]
)
_DEDUP_SLOT = np.dtype([("gen", "<i8"), ("contiguous", "<i8"), ("bits", "<u8", (_WINDOW_WORDS,))])
_ACTOR_DTYPE = np.dtype([("name", f"S{ACTOR_NAME_BYTES}"), ("slots", _DEDUP_SLOT, (2,))])


class ReplayStorageError(RuntimeError):
    """Storage that cannot be created or reopened (wrong geometry, damaged header, ...)."""


class ChunkRejected(ValueError):
    """A chunk that cannot be stored; `reason` says why (counted in `rejected`)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class Geometry:
    """Everything that fixes the size of the storage files; must match to reopen."""

    capacity: int
    obs_capacity: int
    chunk_capacity: int
    obs_size: int
    obs_dtype: str
    max_actors: int

    @classmethod
    def for_capacity(cls, capacity: int, obs_size: int, obs_dtype: str = "float32",
                     obs_capacity_factor: float = 1.1, max_actors: int = 4096) -> Geometry:
        if capacity < 1 or obs_size < 1 or max_actors < 1:
            raise ReplayStorageError("capacity, obs_size and max_actors must be >= 1")
        if obs_dtype not in OBS_DTYPES:
            raise ReplayStorageError(f"obs_dtype must be one of {', '.join(OBS_DTYPES)}, got {obs_dtype!r}")
        if obs_capacity_factor < 1.0:
            raise ReplayStorageError("obs_capacity_factor must be >= 1.0")
        return cls(capacity=capacity, obs_capacity=math.ceil(capacity * obs_capacity_factor),
                   chunk_capacity=capacity // 8 + 16, obs_size=obs_size, obs_dtype=obs_dtype,
                   max_actors=max_actors)

    def bytes_per_transition(self) -> float:
        obs = self.obs_capacity * self.obs_size * np.dtype(OBS_DTYPES[self.obs_dtype]).itemsize
        chunks = self.chunk_capacity * _CHUNK_DTYPE.itemsize
        return (obs + chunks) / self.capacity + 20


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


@dataclass
class _Header:
    gen: int = 0
    t_start: int = 0
    t_end: int = 0
    obs_end: int = 0
    c_start: int = 0
    c_end: int = 0
    num_actors: int = 0
    inserted_chunks: int = 0
    inserted: int = 0
    sampled: int = 0
    duplicates: int = 0
    rejected: int = 0
    window_slides: int = 0

    def pack(self) -> bytes:
        body = _HEADER.pack(_HEADER_MAGIC, self.gen, self.t_start, self.t_end, self.obs_end, self.c_start,
                            self.c_end, self.num_actors, self.inserted_chunks, self.inserted, self.sampled,
                            self.duplicates, self.rejected, self.window_slides)
        return body + struct.pack("<I", zlib.crc32(body))

    @classmethod
    def unpack(cls, raw: bytes) -> _Header | None:
        body, crc = raw[: _HEADER.size], raw[_HEADER.size: _HEADER.size + 4]
        if zlib.crc32(body) != struct.unpack("<I", crc)[0]:
            return None
        magic, *values = _HEADER.unpack(body)
        if magic != _HEADER_MAGIC:
            return None
        return cls(*values)


class _ActorDedup:
    """In-memory dedup state of one actor: every seq < contiguous is stored, plus `above`."""

    __slots__ = ("index", "contiguous", "above")

    def __init__(self, index: int, contiguous: int = 0, above: set[int] | None = None):
        self.index = index
        self.contiguous = contiguous
        self.above = above if above is not None else set()

    def contains(self, seq: int) -> bool:
        return seq < self.contiguous or seq in self.above

    def add(self, seq: int) -> bool:
        """Record `seq`; returns True when the window had to slide (a gap given up)."""
        self.above.add(seq)
        while self.contiguous in self.above:
            self.above.discard(self.contiguous)
            self.contiguous += 1
        slid = False
        if self.above and max(self.above) - self.contiguous >= DEDUP_WINDOW:
            self.contiguous = max(self.above) - DEDUP_WINDOW + 1
            self.above = {s for s in self.above if s >= self.contiguous}
            while self.contiguous in self.above:
                self.above.discard(self.contiguous)
                self.contiguous += 1
            slid = True
        return slid

    def bits(self) -> np.ndarray:
        words = np.zeros(_WINDOW_WORDS, dtype=np.uint64)
        for s in self.above:
            offset = s - self.contiguous
            words[offset // 64] |= np.uint64(1) << np.uint64(offset % 64)
        return words

    @classmethod
    def from_bits(cls, index: int, contiguous: int, words: np.ndarray) -> _ActorDedup:
        above = set()
        for w in range(_WINDOW_WORDS):
            word = int(words[w])
            while word:
                low = word & -word
                above.add(contiguous + w * 64 + low.bit_length() - 1)
                word ^= low
        return cls(index, contiguous, above)


class ReplayBuffer:
    """FIFO replay of n-step transitions in memory-mapped files; thread-safe.

    Create with `ReplayBuffer.create(dir, geometry)` or `ReplayBuffer.open_or_create(...)`,
    reopen with `ReplayBuffer.open(dir)`. `insert(chunk)` returns "stored" or "duplicate" (raises
    `ChunkRejected` for invalid chunks); `sample(batch_size, rng)` returns a `common.wire.Batch`
    drawn uniformly (or by priority with `prioritized=True`) over live transitions.
    """

    def __init__(self, directory: Path, geometry: Geometry, *, fresh: bool, fsync: bool = False,
                 prioritized: bool = False, priority_alpha: float = 0.6, priority_beta: float = 0.4):
        self.directory = Path(directory)
        self.geometry = g = geometry
        self.fsync = fsync
        self._lock = threading.Lock()
        mode = "w+" if fresh else "r+"
        d = self.directory
        self._obs = np.memmap(d / "obs.bin", dtype=OBS_DTYPES[g.obs_dtype], mode=mode,
                              shape=(g.obs_capacity, g.obs_size))
        self._obs_slot = np.memmap(d / "obs_slot.bin", dtype=np.int32, mode=mode, shape=(g.capacity,))
        self._next_slot = np.memmap(d / "next_slot.bin", dtype=np.int32, mode=mode, shape=(g.capacity,))
        self._action = np.memmap(d / "action.bin", dtype=np.int32, mode=mode, shape=(g.capacity,))
        self._reward = np.memmap(d / "reward.bin", dtype=np.float32, mode=mode, shape=(g.capacity,))
        self._discount = np.memmap(d / "discount.bin", dtype=np.float32, mode=mode, shape=(g.capacity,))
        self._chunks = np.memmap(d / "chunks.bin", dtype=_CHUNK_DTYPE, mode=mode, shape=(g.chunk_capacity,))
        self._actors = np.memmap(d / "actors.bin", dtype=_ACTOR_DTYPE, mode=mode, shape=(g.max_actors,))
        self._header_map = np.memmap(d / "header.bin", dtype=np.uint8, mode=mode, shape=(2 * _HEADER_SLOT,))
        self._data_maps = (self._obs, self._obs_slot, self._next_slot, self._action, self._reward,
                           self._discount, self._chunks, self._actors)
        if fresh:
            self._fill_sentinels()
            self._h = _Header()
            self._write_header()
            self._write_header()  # both slots valid from the start
        else:
            self._h = self._read_header()
        self._dedup: dict[str, _ActorDedup] = {}
        self._load_dedup()
        self.prioritized = prioritized
        self.priority_alpha = priority_alpha
        self.priority_beta = priority_beta
        self._tree: _SumTree | None = None
        if prioritized:
            self._tree = _SumTree(g.capacity)
            self._max_priority = 1.0
            for start, count in self._live_transition_ranges():
                self._tree.set(np.arange(start, start + count) % g.capacity, np.ones(count))
        self._closed = False

    # ---- construction ------------------------------------------------------------------
    @classmethod
    def create(cls, directory: str | Path, geometry: Geometry, **options) -> ReplayBuffer:
        """New storage in `directory` (must not already hold a buffer)."""
        d = Path(directory)
        if (d / "meta.json").exists():
            raise ReplayStorageError(f"{d} already holds a replay buffer; open it instead")
        d.mkdir(parents=True, exist_ok=True)
        buffer = cls(d, geometry, fresh=True, **options)
        meta = {"storage_version": STORAGE_VERSION, **geometry.__dict__}
        tmp = d / "meta.json.tmp"
        tmp.write_text(json.dumps(meta, indent=1))
        os.replace(tmp, d / "meta.json")  # meta.json last: its presence means complete storage
        return buffer

    @classmethod
    def open(cls, directory: str | Path, expected: Geometry | None = None, **options) -> ReplayBuffer:
        """Reopen existing storage and carry on; `expected` (if given) must match its geometry."""
        d = Path(directory)
        try:
            meta = json.loads((d / "meta.json").read_text())
        except FileNotFoundError:
            raise ReplayStorageError(f"{d} holds no replay buffer (no meta.json)") from None
        except (OSError, ValueError) as e:
            raise ReplayStorageError(f"{d}/meta.json is unreadable: {e}") from None
        if meta.pop("storage_version", None) != STORAGE_VERSION:
            raise ReplayStorageError(f"{d}: storage version is not {STORAGE_VERSION}")
        try:
            geometry = Geometry(**meta)
        except TypeError as e:
            raise ReplayStorageError(f"{d}/meta.json: {e}") from None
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
            self._write_header()
            for m in (*self._data_maps, self._header_map):
                m.flush()
            self._closed = True

    def __enter__(self) -> ReplayBuffer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- inserting ---------------------------------------------------------------------
    def insert(self, chunk: Chunk) -> str:
        """Store a chunk: "stored", or "duplicate" if (actor, seq) is already stored.

        Raises `ChunkRejected` (and counts it) when the chunk does not fit this buffer.
        Returns only after data and header are written, so the caller may acknowledge.
        """
        with self._lock:
            try:
                m, k = self._validate(chunk)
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
                dedup = self._register_actor(chunk.actor)
            self._store(chunk, m, k, dedup)
            return "stored"

    def _validate(self, chunk: Chunk) -> tuple[int, int]:
        g = self.geometry
        obs = chunk.obs
        if not isinstance(chunk.actor, str) or not chunk.actor:
            raise ChunkRejected("actor must be a non-empty string")
        if len(chunk.actor.encode()) > ACTOR_NAME_BYTES:
            raise ChunkRejected(f"actor id longer than {ACTOR_NAME_BYTES} bytes")
        if not isinstance(chunk.seq, int) or chunk.seq < 0:
            raise ChunkRejected("seq must be an integer >= 0")
        if not isinstance(obs, np.ndarray) or obs.ndim != 2 or obs.shape[1] != g.obs_size:
            shape = getattr(obs, "shape", None)
            raise ChunkRejected(f"obs shape {shape} does not match observation size {g.obs_size}")
        m = obs.shape[0]
        k = len(chunk.action)
        if k < 1 or m < 1:
            raise ChunkRejected("empty chunk")
        for name in ("obs_index", "next_obs_index", "reward", "discount"):
            if np.shape(getattr(chunk, name)) != (k,):
                raise ChunkRejected(f"{name} must have shape ({k},)")
        if k > g.capacity or m > g.obs_capacity:
            raise ChunkRejected(f"chunk of {k} transitions / {m} observations exceeds the buffer")
        for name in ("obs_index", "next_obs_index"):
            index = getattr(chunk, name)
            if index.min() < 0 or index.max() >= m:
                raise ChunkRejected(f"{name} out of range [0, {m})")
        if chunk.action.min() < 0 or chunk.action.max() > np.iinfo(np.int32).max:
            raise ChunkRejected("action out of range")
        if not (np.isfinite(obs).all() and np.isfinite(chunk.reward).all() and np.isfinite(chunk.discount).all()):
            raise ChunkRejected("non-finite values")
        if g.obs_dtype == "float16" and np.abs(obs).max() > np.finfo(np.float16).max:
            raise ChunkRejected("observation values beyond the float16 storage range")
        return m, k

    def _register_actor(self, name: str) -> _ActorDedup:
        h = self._h
        row = self._actors[h.num_actors]
        row["name"] = name.encode()
        row["slots"]["gen"] = -1
        # committed (num_actors + 1) together with this actor's first chunk
        dedup = _ActorDedup(h.num_actors)
        self._dedup[name] = dedup
        h.num_actors += 1
        return dedup

    def _store(self, chunk: Chunk, m: int, k: int, dedup: _ActorDedup) -> None:
        g, h = self.geometry, self._h
        # 1. evict whole chunks whose rows the new chunk would overwrite; commit that first
        evicted = 0
        while h.c_start < h.c_end:
            oldest = self._chunks[h.c_start % g.chunk_capacity]
            if (int(oldest["o_start"]) < h.obs_end + m - g.obs_capacity
                    or int(oldest["t_start"]) < h.t_end + k - g.capacity
                    or h.c_end + 1 - h.c_start > g.chunk_capacity):
                h.c_start += 1
                evicted += int(oldest["t_count"])
            else:
                break
        if evicted or h.c_start == h.c_end:
            h.t_start = int(self._chunks[h.c_start % g.chunk_capacity]["t_start"]) if h.c_start < h.c_end else h.t_end
        if evicted:
            if self._tree is not None:
                self._tree.set(np.arange(h.t_start - evicted, h.t_start) % g.capacity, np.zeros(evicted))
            self._commit()
        # 2. data
        obs_slots = _ring_slots(h.obs_end, m, g.obs_capacity)
        self._obs[obs_slots] = chunk.obs
        t_slots = _ring_slots(h.t_end, k, g.capacity)
        self._obs_slot[t_slots] = (h.obs_end + chunk.obs_index.astype(np.int64)) % g.obs_capacity
        self._next_slot[t_slots] = (h.obs_end + chunk.next_obs_index.astype(np.int64)) % g.obs_capacity
        self._action[t_slots] = chunk.action
        self._reward[t_slots] = chunk.reward
        self._discount[t_slots] = chunk.discount
        row = self._chunks[h.c_end % g.chunk_capacity]
        row["actor"], row["t_count"], row["o_count"] = dedup.index, k, m
        row["seq"], row["t_start"], row["o_start"] = chunk.seq, h.t_end, h.obs_end
        row["weights_version"] = chunk.weights_version
        # 3. this actor's dedup record, stamped with the generation about to be committed
        if dedup.add(chunk.seq):
            h.window_slides += 1
        slots = self._actors[dedup.index]["slots"]
        target = 0 if slots[0]["gen"] <= slots[1]["gen"] else 1
        slots[target] = (h.gen + 1, dedup.contiguous, dedup.bits())
        # 4. commit
        if self._tree is not None:
            self._tree.set(t_slots, np.full(k, self._max_priority ** self.priority_alpha))
        h.t_end += k
        h.obs_end += m
        h.c_end += 1
        if h.c_start == h.c_end - 1:
            h.t_start = h.t_end - k
        h.inserted += k
        h.inserted_chunks += 1
        self._commit()

    def _commit(self) -> None:
        if self.fsync:
            for arr in self._data_maps:
                arr.flush()
        self._write_header()
        if self.fsync:
            self._header_map.flush()

    def _write_header(self) -> None:
        self._h.gen += 1
        raw = np.frombuffer(self._h.pack(), dtype=np.uint8)
        start = (self._h.gen % 2) * _HEADER_SLOT
        self._header_map[start:start + raw.size] = raw

    def _read_header(self) -> _Header:
        candidates = []
        for slot in range(2):
            raw = bytes(self._header_map[slot * _HEADER_SLOT:(slot + 1) * _HEADER_SLOT])
            header = _Header.unpack(raw)
            if header is not None:
                candidates.append(header)
        if not candidates:
            raise ReplayStorageError(f"{self.directory}: both header slots are damaged")
        return max(candidates, key=lambda hd: hd.gen)

    def _load_dedup(self) -> None:
        committed = self._h.gen
        for i in range(self._h.num_actors):
            row = self._actors[i]
            slots = row["slots"]
            for s in range(2):  # writes newer than the committed header never happened
                if slots[s]["gen"] > committed:
                    slots[s]["gen"] = -1
            best = 0 if slots[0]["gen"] >= slots[1]["gen"] else 1
            name = bytes(row["name"]).decode(errors="replace")
            if slots[best]["gen"] < 0:
                self._dedup[name] = _ActorDedup(i)
            else:
                self._dedup[name] = _ActorDedup.from_bits(i, int(slots[best]["contiguous"]), slots[best]["bits"])

    def _fill_sentinels(self) -> None:
        step = max(1, (1 << 24) // (self.geometry.obs_size * self._obs.itemsize))  # ~16 MB at a time
        for start in range(0, self.geometry.obs_capacity, step):
            self._obs[start:start + step] = np.nan
        for arr in (self._obs_slot, self._next_slot, self._action):
            arr[:] = -1
        self._reward[:] = np.nan
        self._discount[:] = np.nan
        self._chunks["actor"] = -1
        self._chunks["seq"] = -1
        self._actors["slots"]["gen"] = -1

    # ---- sampling ----------------------------------------------------------------------
    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        """`batch_size` transitions drawn with replacement from the live ones.

        Uniform by default (is_weight all 1); with prioritized replay P(i) ~ p_i^alpha and
        is_weight = (N P(i))^-beta / max. `indices` are absolute positions for `update_priorities`.
        Raises ValueError when the buffer is empty.
        """
        with self._lock:
            g, h = self.geometry, self._h
            size = h.t_end - h.t_start
            if size <= 0:
                raise ValueError("the replay buffer is empty")
            if self._tree is None:
                positions = rng.integers(h.t_start, h.t_end, size=batch_size, dtype=np.int64)
                slots = positions % g.capacity
                is_weight = np.ones(batch_size, dtype=np.float32)
            else:
                slots = self._tree.sample(batch_size, rng)
                dead = self._tree.leaves[slots] <= 0  # float rounding at a boundary: redraw uniformly
                if dead.any():
                    slots[dead] = rng.integers(h.t_start, h.t_end, size=int(dead.sum())) % g.capacity
                # absolute position of each slot: the live window holds each slot at most once
                positions = h.t_start + (slots - h.t_start) % g.capacity
                probs = self._tree.leaves[slots] / self._tree.total
                w = (size * probs) ** (-self.priority_beta)
                is_weight = (w / w.max()).astype(np.float32)
            obs_slot = self._obs_slot[slots]
            next_slot = self._next_slot[slots]
            batch = Batch(
                obs=np.asarray(self._obs[obs_slot], dtype=np.float32),
                action=self._action[slots].astype(np.int64),
                reward=np.array(self._reward[slots]),
                discount=np.array(self._discount[slots]),
                next_obs=np.asarray(self._obs[next_slot], dtype=np.float32),
                indices=positions.astype(np.int64),
                is_weight=is_weight,
            )
            h.sampled += batch_size
            return batch

    def update_priorities(self, indices: np.ndarray, priorities: np.ndarray) -> int:
        """Set priorities of sampled transitions (absolute `indices` from a Batch).

        Indices no longer live (evicted since) are skipped; returns how many were updated.
        A no-op without prioritized replay.
        """
        if self._tree is None:
            return 0
        indices = np.asarray(indices, dtype=np.int64)
        priorities = np.asarray(priorities, dtype=np.float64)
        if indices.shape != priorities.shape or indices.ndim != 1:
            raise ValueError("indices and priorities must be 1-D of the same length")
        with self._lock:
            h = self._h
            keep = (indices >= h.t_start) & (indices < h.t_end) & np.isfinite(priorities) & (priorities >= 0)
            p = priorities[keep] + 1e-6
            if p.size:
                self._max_priority = max(self._max_priority, float(p.max()))
                self._tree.set(indices[keep] % self.geometry.capacity, p ** self.priority_alpha)
            return int(keep.sum())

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
            names = {d.index: name for name, d in self._dedup.items()}
            g, h = self.geometry, self._h
            rows = self._chunks[_ring_slots(h.c_start, h.c_end - h.c_start, g.chunk_capacity)]
            return [(names[int(a)], int(s)) for a, s in zip(rows["actor"], rows["seq"], strict=True)]

    def stored_seqs(self, actor: str) -> list[int]:
        """Seqs of `actor` now in the buffer, in insertion order."""
        return [seq for name, seq in self.live_chunks() if name == actor]

    def live_transitions(self) -> dict[str, np.ndarray]:
        """Copies of every live transition (obs and next_obs gathered); for tests and tools."""
        with self._lock:
            g, h = self.geometry, self._h
            slots = _ring_slots(h.t_start, h.t_end - h.t_start, g.capacity)
            return {
                "obs": np.asarray(self._obs[self._obs_slot[slots]], dtype=np.float32),
                "next_obs": np.asarray(self._obs[self._next_slot[slots]], dtype=np.float32),
                "action": np.array(self._action[slots]),
                "reward": np.array(self._reward[slots]),
                "discount": np.array(self._discount[slots]),
            }

    def _live_transition_ranges(self):
        h = self._h
        yield h.t_start, h.t_end - h.t_start


def _ring_slots(start: int, count: int, size: int) -> np.ndarray | slice:
    """Slots of positions start..start+count in a ring of `size`: a slice unless it wraps."""
    first = start % size
    if first + count <= size:
        return slice(first, first + count)
    return np.arange(start, start + count, dtype=np.int64) % size


class _SumTree:
    """Sum tree over `capacity` leaves: O(log n) updates and proportional sampling (vectorized)."""

    def __init__(self, capacity: int):
        self.capacity = capacity
        self.size = 1 << max(1, (capacity - 1).bit_length())
        self.nodes = np.zeros(2 * self.size, dtype=np.float64)

    @property
    def leaves(self) -> np.ndarray:
        return self.nodes[self.size:self.size + self.capacity]

    @property
    def total(self) -> float:
        return float(self.nodes[1])

    def set(self, slots: np.ndarray | slice, values: np.ndarray) -> None:
        if isinstance(slots, slice):
            slots = np.arange(slots.start, slots.stop)
        leaves = np.asarray(slots, dtype=np.int64) + self.size
        if leaves.size == 0:
            return
        self.nodes[leaves] = values
        idx = np.unique(leaves)
        while idx[0] > 1:
            idx = np.unique(idx // 2)
            self.nodes[idx] = self.nodes[2 * idx] + self.nodes[2 * idx + 1]

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        total = self.total
        # stratified: one draw per equal segment of the total mass
        targets = (np.arange(n) + rng.random(n)) * (total / n)
        idx = np.ones(n, dtype=np.int64)
        while idx[0] < self.size:
            left = 2 * idx
            go_right = targets >= self.nodes[left]
            targets = np.where(go_right, targets - self.nodes[left], targets)
            idx = np.where(go_right, left + 1, left)
        slots = idx - self.size
        return np.minimum(slots, self.capacity - 1)
