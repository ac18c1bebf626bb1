"""The replay buffer's files: memory maps of its rings, the geometry in meta.json, a crash-safe header.

Every array is an `np.memmap` of a file in the storage directory; unwritten slots hold sentinels
(NaN observations, rewards and discounts, -1 indices and actions) so tests catch reads of unwritten
slots. A small header (positions, counters, number of actors) sits in two alternating fixed-size
slots, each with a generation number and a CRC32; reopening takes the valid slot with the highest
generation. `meta.json` (storage version and `Geometry`) is written last when storage is created:
its presence means complete storage.
"""

from __future__ import annotations

import json
import math
import os
import struct
import zlib
from dataclasses import astuple, dataclass
from pathlib import Path

import numpy as np

from replay.dedup import ACTOR_DTYPE

STORAGE_VERSION = 2  # 2: dedup rows per actor incarnation
OBS_DTYPES = {"float32": np.float32, "float16": np.float16}

_HEADER_MAGIC = b"ARZRPLY1"
# magic, generation, t_start, t_end, obs_end, c_start, c_end, num_actors,
# inserted_chunks, inserted, sampled, duplicates, rejected, unannounced, implausible, then crc32
_HEADER = struct.Struct("<8s14q")
_HEADER_SLOT = 128

CHUNK_DTYPE = np.dtype(
    [("actor", "<i4"), ("t_count", "<i4"), ("o_count", "<i4"), ("_pad", "<i4"),
     ("seq", "<i8"), ("t_start", "<i8"), ("o_start", "<i8"), ("weights_version", "<i8")]
)


class ReplayStorageError(RuntimeError):
    """Storage that cannot be created or reopened (wrong geometry, damaged header, ...)."""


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
        chunks = self.chunk_capacity * CHUNK_DTYPE.itemsize
        return (obs + chunks) / self.capacity + 20

    def write_meta(self, directory: Path) -> None:
        meta = {"storage_version": STORAGE_VERSION, **self.__dict__}
        tmp = directory / "meta.json.tmp"
        tmp.write_text(json.dumps(meta, indent=1))
        os.replace(tmp, directory / "meta.json")

    @classmethod
    def read_meta(cls, directory: Path) -> Geometry:
        try:
            meta = json.loads((directory / "meta.json").read_text())
        except FileNotFoundError:
            raise ReplayStorageError(f"{directory} holds no replay buffer (no meta.json)") from None
        except (OSError, ValueError) as e:
            raise ReplayStorageError(f"{directory}/meta.json is unreadable: {e}") from None
        if meta.pop("storage_version", None) != STORAGE_VERSION:
            raise ReplayStorageError(f"{directory}: storage version is not {STORAGE_VERSION}")
        try:
            return cls(**meta)
        except TypeError as e:
            raise ReplayStorageError(f"{directory}/meta.json: {e}") from None


@dataclass
class Header:
    """Ring positions (monotonically increasing) and counters; what a commit makes durable."""

    gen: int = 0
    t_start: int = 0
    t_end: int = 0
    obs_end: int = 0
    c_start: int = 0
    c_end: int = 0
    num_actors: int = 0  # rows of the actors table in use (actor incarnations)
    inserted_chunks: int = 0
    inserted: int = 0
    sampled: int = 0
    duplicates: int = 0
    rejected: int = 0  # every chunk refused by the buffer, including the two below
    unannounced: int = 0  # chunks of an incarnation without a live liveliness token
    implausible: int = 0  # chunks whose seq lies outside their incarnation's window

    def pack(self) -> bytes:
        body = _HEADER.pack(_HEADER_MAGIC, *astuple(self))  # the fields in declaration order
        return body + struct.pack("<I", zlib.crc32(body))

    @classmethod
    def unpack(cls, raw: bytes) -> Header | None:
        body, crc = raw[: _HEADER.size], raw[_HEADER.size: _HEADER.size + 4]
        if zlib.crc32(body) != struct.unpack("<I", crc)[0]:
            return None
        magic, *values = _HEADER.unpack(body)
        if magic != _HEADER_MAGIC:
            return None
        return cls(*values)


class StorageFiles:
    """The memory-mapped files of one buffer: `obs`, the transition rings, `chunks`, `actors`, the header."""

    def __init__(self, directory: Path, g: Geometry, *, fresh: bool, fsync: bool):
        self.directory = directory
        self.fsync = fsync
        mode = "w+" if fresh else "r+"
        d = directory
        self.obs = np.memmap(d / "obs.bin", dtype=OBS_DTYPES[g.obs_dtype], mode=mode,
                             shape=(g.obs_capacity, g.obs_size))
        self.obs_slot = np.memmap(d / "obs_slot.bin", dtype=np.int32, mode=mode, shape=(g.capacity,))
        self.next_slot = np.memmap(d / "next_slot.bin", dtype=np.int32, mode=mode, shape=(g.capacity,))
        self.action = np.memmap(d / "action.bin", dtype=np.int32, mode=mode, shape=(g.capacity,))
        self.reward = np.memmap(d / "reward.bin", dtype=np.float32, mode=mode, shape=(g.capacity,))
        self.discount = np.memmap(d / "discount.bin", dtype=np.float32, mode=mode, shape=(g.capacity,))
        self.chunks = np.memmap(d / "chunks.bin", dtype=CHUNK_DTYPE, mode=mode, shape=(g.chunk_capacity,))
        self.actors = np.memmap(d / "actors.bin", dtype=ACTOR_DTYPE, mode=mode, shape=(g.max_actors,))
        self._header_map = np.memmap(d / "header.bin", dtype=np.uint8, mode=mode, shape=(2 * _HEADER_SLOT,))
        self._data_maps = (self.obs, self.obs_slot, self.next_slot, self.action, self.reward, self.discount,
                           self.chunks, self.actors)
        if fresh:
            self._fill_sentinels(g)

    def commit(self, h: Header) -> None:
        """Make everything written so far durable as generation h.gen + 1 (data first when fsync)."""
        if self.fsync:
            for arr in self._data_maps:
                arr.flush()
        self.write_header(h)
        if self.fsync:
            self._header_map.flush()

    def write_header(self, h: Header) -> None:
        h.gen += 1
        raw = np.frombuffer(h.pack(), dtype=np.uint8)
        start = (h.gen % 2) * _HEADER_SLOT
        self._header_map[start:start + raw.size] = raw

    def read_header(self) -> Header:
        candidates = []
        for slot in range(2):
            header = Header.unpack(bytes(self._header_map[slot * _HEADER_SLOT:(slot + 1) * _HEADER_SLOT]))
            if header is not None:
                candidates.append(header)
        if not candidates:
            raise ReplayStorageError(f"{self.directory}: both header slots are damaged")
        return max(candidates, key=lambda hd: hd.gen)

    def flush(self) -> None:
        for m in (*self._data_maps, self._header_map):
            m.flush()

    def _fill_sentinels(self, g: Geometry) -> None:
        step = max(1, (1 << 24) // (g.obs_size * self.obs.itemsize))  # ~16 MB at a time
        for start in range(0, g.obs_capacity, step):
            self.obs[start:start + step] = np.nan
        for arr in (self.obs_slot, self.next_slot, self.action):
            arr[:] = -1
        self.reward[:] = np.nan
        self.discount[:] = np.nan
        self.chunks["actor"] = -1
        self.chunks["seq"] = -1
        self.actors["slots"]["gen"] = -1
