"""The replay buffer's files: memory maps of its rings, the geometry in meta.json, a crash-safe header.

Every array is an `np.memmap` of a file in the storage directory; unwritten slots hold sentinels
(NaN observations, rewards, discounts and priorities, -1 indices and actions) so tests catch reads of
unwritten slots. `priority.bin` holds each transition's last known absolute TD error (NaN: none known),
whatever `replay.prioritized` says, so that a buffer reopened with it on rebuilds its sum tree
(replay/priorities.py) from the priorities it had. A small header (positions, counters, number of
actors) sits in two alternating fixed-size slots, each with a generation number and a CRC32;
reopening takes the valid slot with the highest generation. `meta.json` (storage version and
`Geometry`) is written last when storage is created: its presence means complete storage. Storage of
the version before this one (no priorities) is upgraded when reopened (`upgrade_storage`).

The files' disk blocks are reserved (`posix_fallocate`) when the storage is created or reopened:
a memory-mapped write to a page the file system has no room for kills the process with SIGBUS, so
too little space must be an error at start, saying how much is needed and free.
"""

from __future__ import annotations

import errno
import json
import math
import os
import shutil
import struct
import zlib
from dataclasses import astuple, dataclass
from pathlib import Path

import numpy as np

from replay.dedup import ACTOR_DTYPE

STORAGE_VERSION = 3  # 2: dedup rows per actor incarnation; 3: a priority per transition
UPGRADABLE_VERSION = 2  # storage one version older, which `upgrade_storage` brings to this one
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
        return (obs + chunks) / self.capacity + 24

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
        version = meta.pop("storage_version", None)
        if version != STORAGE_VERSION:
            raise ReplayStorageError(f"{directory} holds replay storage of version {version!r}, this replay reads "
                                     f"version {STORAGE_VERSION}: move it aside (or set replay.storage_dir) to start "
                                     "an empty buffer")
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


def upgrade_storage(directory: Path) -> bool:
    """Bring storage of UPGRADABLE_VERSION (no `priority.bin`) to STORAGE_VERSION: the priorities file
    with no priority known (NaN), then meta.json. True if it did; anything else is left to `read_meta`."""
    try:
        meta = json.loads((directory / "meta.json").read_text())
        if meta.get("storage_version") != UPGRADABLE_VERSION:
            return False
        geometry = Geometry(**{k: v for k, v in meta.items() if k != "storage_version"})
    except (OSError, ValueError, TypeError, AttributeError):
        return False  # read_meta says what is wrong with it
    try:
        priority = np.memmap(directory / "priority.bin", dtype=np.float32, mode="w+", shape=(geometry.capacity,))
        priority[:] = np.nan
        priority.flush()
        del priority
    except OSError as e:
        raise ReplayStorageError(f"cannot add the priorities file to the replay storage in {directory}: "
                                 f"{e.strerror or e}") from None
    geometry.write_meta(directory)  # last: its version says the storage is complete
    return True


def storage_files(g: Geometry) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    """Every file of the storage: its name, element type and shape."""
    return {
        "obs.bin": (np.dtype(OBS_DTYPES[g.obs_dtype]), (g.obs_capacity, g.obs_size)),
        "obs_slot.bin": (np.dtype(np.int32), (g.capacity,)),
        "next_slot.bin": (np.dtype(np.int32), (g.capacity,)),
        "action.bin": (np.dtype(np.int32), (g.capacity,)),
        "reward.bin": (np.dtype(np.float32), (g.capacity,)),
        "discount.bin": (np.dtype(np.float32), (g.capacity,)),
        "priority.bin": (np.dtype(np.float32), (g.capacity,)),
        "chunks.bin": (CHUNK_DTYPE, (g.chunk_capacity,)),
        "actors.bin": (ACTOR_DTYPE, (g.max_actors,)),
        "header.bin": (np.dtype(np.uint8), (2 * _HEADER_SLOT,)),
    }


def reserve(directory: Path, g: Geometry, *, fresh: bool) -> None:
    """Allocate the disk blocks of every storage file (created when `fresh`, else they must exist at their
    size); raise ReplayStorageError saying what is needed and free when the file system has too little."""
    sizes = {directory / name: dtype.itemsize * math.prod(shape) for name, (dtype, shape) in storage_files(g).items()}
    if not fresh:
        for path, size in sizes.items():
            found = path.stat().st_size if path.is_file() else None
            if found != size:
                raise ReplayStorageError(f"replay storage file {path} has {found} bytes, not {size}: damaged storage")
    missing = sum(max(0, size - (path.stat().st_blocks * 512 if path.exists() else 0)) for path, size in sizes.items())
    free = shutil.disk_usage(directory).free
    total = sum(sizes.values())
    unreserved = "" if missing == total else f" ({_mb(missing)} of it not yet reserved)"
    advice = (f"the replay storage in {directory} needs {_mb(total)}{unreserved}, {_mb(free)} are free: "
              "lower replay.capacity or free space")
    if missing > free:
        raise ReplayStorageError(advice)
    try:
        for path, size in sizes.items():
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                os.posix_fallocate(fd, 0, size)
            finally:
                os.close(fd)
    except OSError as e:
        if fresh:
            for path in sizes:
                path.unlink(missing_ok=True)
        if e.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
            raise ReplayStorageError(f"{advice} ({e.strerror})") from None
        raise ReplayStorageError(f"cannot reserve the replay storage in {directory}: {e}") from None


def _mb(nbytes: int) -> str:
    return f"{nbytes / 1e6:.1f} MB"


class StorageFiles:
    """The memory-mapped files of one buffer: `obs`, the transition rings (`priority` among them), `chunks`,
    `actors`, the header."""

    def __init__(self, directory: Path, g: Geometry, *, fresh: bool, fsync: bool):
        self.directory = directory
        self.fsync = fsync
        reserve(directory, g, fresh=fresh)
        files = storage_files(g)

        def mapped(name: str) -> np.memmap:  # the file is there at its size: mapped, never truncated
            dtype, shape = files[name]
            return np.memmap(directory / name, dtype=dtype, mode="r+", shape=shape)

        self.obs = mapped("obs.bin")
        self.obs_slot = mapped("obs_slot.bin")
        self.next_slot = mapped("next_slot.bin")
        self.action = mapped("action.bin")
        self.reward = mapped("reward.bin")
        self.discount = mapped("discount.bin")
        self.priority = mapped("priority.bin")
        self.chunks = mapped("chunks.bin")
        self.actors = mapped("actors.bin")
        self._header_map = mapped("header.bin")
        self._data_maps = (self.obs, self.obs_slot, self.next_slot, self.action, self.reward, self.discount,
                           self.priority, self.chunks, self.actors)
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
        self.priority[:] = np.nan
        self.chunks["actor"] = -1
        self.chunks["seq"] = -1
        self.actors["slots"]["gen"] = -1
