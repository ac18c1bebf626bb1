"""The training wire format: every message declared once; encoding, decoding and validation follow.

A message is a dataclass whose fields are annotated with what they may hold, e.g.
``seq: Annotated[int, Int()]`` or ``obs: Annotated[np.ndarray, Array("float32", (M, D))]``; the
`message` decorator reads those annotations and registers the kind. Adding a field to a message is
one line. On the wire every message is one msgpack map
``{"v": SCHEMA_VERSION, "kind": <kind>, "run": <run id>, ...fields}``; arrays travel as
``{"dtype": "float32", "shape": [M, D], "data": <raw little-endian bytes>}`` and are decoded with
``np.frombuffer`` (no per-element Python, no pickle anywhere).

The chunk (what an actor sends to `replay/insert`) is one env's contiguous segment of K n-step
transitions over M observations, each observation stored once (M is about K + n, plus one row per
episode end inside the chunk: the finished episode's final observation and the next one's first):

| field            | dtype   | shape  | meaning                                                     |
|------------------|---------|--------|-------------------------------------------------------------|
| `actor`          | str     |        | the sending actor's id                                       |
| `seq`            | int     |        | the incarnation's chunk counter, from 0                      |
| `weights_version`| int     |        | the weights the actor acted with (-1: initial random ones)   |
| `obs`            | float32 | (M, D) | every observation the transitions reference                  |
| `obs_index`      | int32   | (K,)   | row of each transition's observation s_t in `obs`            |
| `next_obs_index` | int32   | (K,)   | row of s_{t+k} (at an episode end: its final observation)    |
| `action`         | int64   | (K,)   | the action taken in s_t, in [0, NUM_ACTIONS)                 |
| `reward`         | float32 | (K,)   | sum_{j<k} gamma^j r_{t+j}, k = min(n, steps to the end)      |
| `discount`       | float32 | (K,)   | gamma^k, or 0 where the episode terminated within k steps    |
| `incarnation`    | str     |        | the actor session's zenoh id, as its liveliness token names it; |
|                  |         |        | (actor, incarnation, seq) is the replay's dedup key         |
| `priority`       | float32 | (K,)/(0,) | each transition's absolute TD error under the actor's network |
|                  |         |        | (Ape-X initial priorities); (0,) when `replay.prioritized` is off |

A batch (the reply to `replay/sample`) holds the chunk's per-transition fields with observations
gathered (`obs`, `action`, `reward`, `discount`, `next_obs`), plus two for prioritized replay
(`replay.prioritized`, replay/priorities.py), which also has one message from the learner back to
the replay:

| message / field            | dtype   | shape | meaning                                                   |
|----------------------------|---------|-------|-----------------------------------------------------------|
| `batch.index`              | int64   | (B,)  | each transition's insert position in the replay (slot =   |
|                            |         |       | position % capacity; below the oldest live one: overwritten) |
| `batch.weight`             | float32 | (B,)  | importance-sampling weight (N P(i))^-beta / the batch's   |
|                            |         |       | largest, in (0, 1]; 1 when sampling is uniform            |
| `priority_update.index`    | int64   | (P,)  | positions the learner trained on (its `batch.index`)      |
| `priority_update.priority` | float32 | (P,)  | their new absolute TD errors, in [0, MAX_PRIORITY]        |

Priorities travel as absolute TD errors (the replay adds `priority_eps` and raises them to
`priority_alpha`), clipped to MAX_PRIORITY by their senders, far above any TD error of this reward
scale, so a diverging network's chunks are never refused for them.

``decode`` trusts nothing: it checks the payload size before unpacking, then the schema version, the
kind, the run id, the exact key set, every field's type and range, every array's dtype, shape, byte
length and finiteness, and the consistency between arrays (a dimension named in several shapes has
one length; indices lie inside the array they index). Any violation raises `WireError` whose
``reason`` is one short machine-readable word:

| reason        | meaning                                                                  |
|---------------|--------------------------------------------------------------------------|
| `bad_msgpack` | not msgpack, truncated, trailing bytes, or not a map                     |
| `version`     | missing or different schema version                                      |
| `run`         | missing run id, or another run's message                                 |
| `kind`        | unknown kind, or not one of the kinds the receiver expects               |
| `field`       | missing/extra key, wrong type (bool is not int), value out of its range  |
| `dtype`       | array dtype not the allowed one                                          |
| `shape`       | array shape wrong, inconsistent with the other arrays, or below its minimum |
| `nonfinite`   | NaN or infinity in a float field or array                                |
| `size`        | payload, string, list, map or array dimension larger than its limit      |
| `implausible` | well-formed, but a value this run's processes cannot produce (below)     |

Plausible, not only well-formed: an array field may name the range it lies in (``within=``), and
`decode` given a `Plausibility` (built from the run's config by `Plausibility.for_config`) checks it:

| within         | fields                        | what the run can produce                               |
|----------------|-------------------------------|--------------------------------------------------------|
| `observation`  | chunk and batch observations  | each input within `observation_bounds` (common/arena/   |
|                |                               | observation.py): laser in [range_min, range_max], goal  |
|                |                               | distance in [0, arena diagonal], angles in [-pi, pi],   |
|                |                               | semantic clearances within their layout's range         |
| `nstep_reward` | chunk and batch `reward`      | sum_{j<k} gamma^j r_j, k <= n, each r_j within a reward |
|                |                               | table of the run (the config's, the safety phase's):    |
|                |                               | k shaping steps with discount gamma^k, a terminal last  |
|                |                               | one with discount 0 (`nstep_reward_bounds` in           |
|                |                               | common/arena/rewards.py)                                |
| `discount`     | chunk and batch `discount`    | 0, or gamma^k for k in 1..n                             |

Bounds are widened by PLAUSIBLE_TOLERANCE (relative) for float32 rounding of values computed in float64.

Decoded arrays are read-only views into the received payload (zero copy); copy them
(``np.array(x)``) where a writable array is needed, e.g. before ``torch.from_numpy``.

Receivers catch `WireError`, count it by reason, log it and drop the message; they never crash.
msgspec serves as the msgpack codec (faster than msgpack-python on these payloads, same bytes).
"""

from __future__ import annotations

import dataclasses
import math
import re
import typing
from dataclasses import dataclass
from typing import Annotated, Any

import msgspec
import numpy as np

from common.arena.actions import NUM_ACTIONS
from common.arena.observation import ObservationLayout, arena_layout, observation_bounds
from common.arena.rewards import nstep_reward_bounds, reward_tables
from common.config import STAGES, Config, RewardConfig

SCHEMA_VERSION = 5  # raised whenever a message changes: peers speaking another version are refused
MAX_MESSAGE_BYTES = 64 * 1024 * 1024  # payloads above this are rejected before unpacking

MAX_ID_CHARS = 128  # actor ids, run ids, layout names, stages
MAX_REASON_CHARS = 1024  # free-text reasons
MAX_CHUNK_TRANSITIONS = 4096  # K
MAX_CHUNK_EXTRA_OBS = 4096  # M <= K + this
MAX_OBS_SIZE = 65536  # D
MAX_BATCH_SIZE = 65536
MAX_NUM_BATCHES = 256
MAX_EPISODES_PER_MESSAGE = 4096
MAX_WEIGHT_ELEMENTS = 64 * 1024 * 1024
MAX_WEIGHT_ARRAYS = 1024
MAX_WEIGHT_NAME_CHARS = 256
MAX_HIDDEN_LAYERS = 64
MAX_HIDDEN_WIDTH = 65536
MAX_REWARD_OVERRIDES = 32
MAX_ARRAY_NDIM = 8
MAX_HOLD_S = 1.0  # longest pause an ack may ask of an actor (replay.limit_inserts); the next ack says again
MAX_PRIORITY = 1e6  # largest |TD error| on the wire; senders clip to it (|Q| of this reward scale stays < 1e4)
MAX_INT = 2**63 - 1
MAX_ZID_CHARS = 32  # a zenoh id (`str(session.zid())`): up to 16 bytes in lowercase hex
_ZID = re.compile(r"[0-9a-f]{1,32}")
PLAUSIBLE_TOLERANCE = 1e-4  # relative slack of every plausibility bound (float32 rounding)
DISCOUNT_TOLERANCE = 1e-6  # a discount this close to 0 or gamma^k is that value in float32

# Array dtypes that may appear on the wire at all (allow-list); each field narrows it further.
ALLOWED_DTYPES = ("float32", "float64", "int32", "int64", "uint8", "bool")
_WIRE_DTYPES = {name: np.dtype(name).newbyteorder("<") for name in ALLOWED_DTYPES}  # name -> decode dtype
_DTYPE_NAMES = {dt: name for name, dt in _WIRE_DTYPES.items()}  # little-endian numpy dtype -> name

CONTROL_COMMANDS = ("stop",)
ACK_STATUSES = ("stored", "duplicate", "rejected")
BATCHES_STATUSES = ("ok", "wait")
# The reward values a phase may override: RewardConfig's float fields (not violation_penalty, a mode).
PHASE_REWARD_FIELDS = tuple(f.name for f in dataclasses.fields(RewardConfig) if f.type in ("float", float))


class WireError(ValueError):
    """A message that must be dropped. ``reason`` is a short machine-readable word (see module doc)."""

    def __init__(self, reason: str, message: str):
        super().__init__(f"{reason}: {message}")
        self.reason = reason


# ---- what a field may hold --------------------------------------------------------------------


class Dim:
    """A named array dimension: every array shape naming it has one length, within [lo, hi].

    A length below ``lo`` is a ``shape`` error, above ``hi`` a ``size`` error.
    """

    def __init__(self, name: str, lo: int, hi: int):
        self.name, self.lo, self.hi = name, lo, hi

    def bind(self, n: int, dims: dict, array: str) -> None:
        """The first length seen for this dimension in a message: check its range and record it."""
        if n < self.lo:
            raise WireError("shape", f"{array} has {self.name}={n}, at least {self.lo} needed")
        if n > self.hi:
            raise WireError("size", f"{array} has {self.name}={n}, at most {self.hi} allowed")
        dims[self] = n


K = Dim("K", 1, MAX_CHUNK_TRANSITIONS)  # transitions of a chunk
M = Dim("M", 1, MAX_CHUNK_TRANSITIONS + MAX_CHUNK_EXTRA_OBS)  # observations of a chunk
D = Dim("D", 1, MAX_OBS_SIZE)  # values per observation (``obs_size`` fixes it when given)
B = Dim("B", 1, MAX_BATCH_SIZE)  # transitions of a batch
P = Dim("P", 1, MAX_BATCH_SIZE)  # priorities of a priority update (one batch's)


class Int:
    """An int (bool is not one) in [lo, hi]."""

    def __init__(self, lo: int = 0, hi: int = MAX_INT):
        self.lo, self.hi = lo, hi

    def decode(self, v: Any, name: str, dims: dict) -> int:
        if type(v) is not int:
            raise WireError("field", f"{name} must be an integer, got {type(v).__name__}")
        if not self.lo <= v <= self.hi:
            raise WireError("field", f"{name}={v} outside [{self.lo}, {self.hi}]")
        return v

    def encode(self, v: Any) -> int:
        return int(v)


class Float:
    """A finite float in [lo, hi]; an int is taken as a float."""

    def __init__(self, lo: float = -math.inf, hi: float = math.inf):
        self.lo, self.hi = lo, hi

    def decode(self, v: Any, name: str, dims: dict) -> float:
        if type(v) is int:
            v = float(v)
        if type(v) is not float:
            raise WireError("field", f"{name} must be a number, got {type(v).__name__}")
        if not math.isfinite(v):
            raise WireError("nonfinite", f"{name} is {v}")
        if not self.lo <= v <= self.hi:
            raise WireError("field", f"{name}={v} outside [{self.lo}, {self.hi}]")
        return v

    def encode(self, v: Any) -> float:
        return float(v)


class Bool:
    """True or False (not 0 or 1)."""

    def decode(self, v: Any, name: str, dims: dict) -> bool:
        if type(v) is not bool:
            raise WireError("field", f"{name} must be a boolean, got {type(v).__name__}")
        return v

    def encode(self, v: Any) -> bool:
        return bool(v)


class Str:
    """A string of at most ``max_chars``; optionally non-empty, or one of ``allowed``."""

    def __init__(self, max_chars: int = MAX_ID_CHARS, *, nonempty: bool = False,
                 allowed: tuple[str, ...] | None = None):
        self.max_chars, self.nonempty, self.allowed = max_chars, nonempty, allowed

    def decode(self, v: Any, name: str, dims: dict) -> str:
        if type(v) is not str:
            raise WireError("field", f"{name} must be a string, got {type(v).__name__}")
        if len(v) > self.max_chars:
            raise WireError("size", f"{name} has {len(v)} characters, at most {self.max_chars} allowed")
        if self.nonempty and not v:
            raise WireError("field", f"{name} must not be empty")
        if self.allowed is not None and v not in self.allowed:
            raise WireError("field", f"{name}={v!r}; allowed: {', '.join(self.allowed)}")
        return v

    def encode(self, v: Any) -> str:
        return v


def _sized(v: Any, kind: type, name: str, max_len: int) -> Any:
    if type(v) is not kind:
        raise WireError("field", f"{name} must be a {'list' if kind is list else 'map'}, got {type(v).__name__}")
    if len(v) > max_len:
        raise WireError("size", f"{name} has {len(v)} entries, at most {max_len} allowed")
    return v


class IntList:
    """A list of at most ``max_len`` ints in [lo, hi]."""

    def __init__(self, lo: int, hi: int, max_len: int):
        self.lo, self.hi, self.max_len = lo, hi, max_len

    def decode(self, v: Any, name: str, dims: dict) -> list[int]:
        _sized(v, list, name, self.max_len)
        if any(type(x) is not int or not self.lo <= x <= self.hi for x in v):
            raise WireError("field", f"{name} must be integers in {self.lo}..{self.hi}, got {str(v)[:64]}")
        return v

    def encode(self, v: Any) -> list[int]:
        return [int(x) for x in v]


class FloatMap:
    """A map of at most ``max_len`` names (each one of ``keys``) to finite floats."""

    def __init__(self, keys: tuple[str, ...], max_len: int):
        self.keys, self.max_len = keys, max_len
        self._value = Float()

    def decode(self, v: Any, name: str, dims: dict) -> dict[str, float]:
        _sized(v, dict, name, self.max_len)
        out = {}
        for key, x in v.items():
            if type(key) is not str or key not in self.keys:
                raise WireError("field", f"{name} key {str(key)[:64]!r}; allowed: {', '.join(self.keys)}")
            out[key] = self._value.decode(x, f"{name}[{key}]", dims)
        return out

    def encode(self, v: Any) -> dict[str, float]:
        return {str(k): float(x) for k, x in v.items()}


class Array:
    """A numpy array of ``dtype`` and ``shape``; float arrays must be finite.

    ``shape``: a tuple of `Dim`s, or None for any shape of up to MAX_ARRAY_NDIM dimensions.
    Values must lie in [lo, hi]; ``below`` (a `Dim`) makes them indices into that dimension;
    ``within`` names the `Plausibility` range they must lie in when the receiver checks plausibility.
    """

    def __init__(self, dtype: str, shape: tuple[Dim, ...] | None, *, lo: float | None = None,
                 hi: float | None = None, below: Dim | None = None, within: str | None = None):
        self.dtype, self.shape, self.lo, self.hi, self.below = dtype, shape, lo, hi, below
        self.within = within
        self._float = dtype.startswith("float")

    def decode(self, v: Any, name: str, dims: dict) -> np.ndarray:
        a = unpack_array(v, self.dtype, name)
        if self.shape is not None:
            if a.ndim != len(self.shape):
                want = "(" + ", ".join(d.name for d in self.shape) + ")"
                raise WireError("shape", f"{name} has shape {a.shape}, expected {want}")
            for dim, n in zip(self.shape, a.shape, strict=True):
                bound = dims.get(dim)
                if bound is None:
                    dim.bind(n, dims, name)
                elif bound != n:
                    raise WireError("shape", f"{name} has {dim.name}={n}, expected {bound}")
        if self._float and a.size and not np.isfinite(a).all():
            raise WireError("nonfinite", f"{name} contains NaN or infinity")
        hi = dims[self.below] - 1 if self.below is not None else self.hi
        if a.size and ((self.lo is not None and a.min() < self.lo) or (hi is not None and a.max() > hi)):
            raise WireError("field", f"{name} has values outside [{self.lo}, {hi}]")
        return a

    def encode(self, v: Any) -> dict:
        return pack_array(np.asarray(v, dtype=self.dtype))


class ArrayMap:
    """Names (1..MAX_WEIGHT_NAME_CHARS characters) to arrays of ``dtype``, any shape, bounded in total."""

    def __init__(self, dtype: str, max_arrays: int, max_elements: int):
        self.array = Array(dtype, None)
        self.max_arrays, self.max_elements = max_arrays, max_elements

    def decode(self, v: Any, name: str, dims: dict) -> dict[str, np.ndarray]:
        _sized(v, dict, name, self.max_arrays)
        out: dict[str, np.ndarray] = {}
        total = 0
        for key, packed in v.items():
            if type(key) is not str or not key or len(key) > MAX_WEIGHT_NAME_CHARS:
                raise WireError("field", f"{name} name {str(key)[:64]!r} must be 1..{MAX_WEIGHT_NAME_CHARS} characters")
            a = self.array.decode(packed, f"{name}[{key}]", dims)
            total += a.size
            if total > self.max_elements:
                raise WireError("size", f"{name} holds more than {self.max_elements} elements")
            out[key] = a
        return out

    def encode(self, v: Any) -> dict[str, dict]:
        return {str(k): self.array.encode(a) for k, a in v.items()}


class ListOf:
    """A list of at most ``max_len`` messages of one type (each validated on its own)."""

    def __init__(self, kind: type, max_len: int):
        self.kind, self.max_len = kind, max_len

    def decode(self, v: Any, name: str, dims: dict) -> list:
        _sized(v, list, name, self.max_len)
        return [_decode_fields(self.kind, x, dims.get(D), plausible=dims.get(_PLAUSIBLE)) for x in v]

    def encode(self, v: Any) -> list[dict]:
        return [_encode_fields(x) for x in v]


# ---- what the run can produce ----------------------------------------------------------------

_PLAUSIBLE = "plausible"  # the key of the receiver's `Plausibility` in a message's decoding context


def _widened(low: Any, high: Any) -> tuple[Any, Any]:
    """[low, high] widened by PLAUSIBLE_TOLERANCE of each bound's magnitude (at least of 1)."""
    return (low - PLAUSIBLE_TOLERANCE * np.maximum(1.0, np.abs(low)),
            high + PLAUSIBLE_TOLERANCE * np.maximum(1.0, np.abs(high)))


class Plausibility:
    """The ranges of the values this run's processes can produce (the `within` table in the module doc).

    Args:
        obs_low, obs_high: (D,) the least and largest value of each observation input.
        transitions: each discount a transition can carry (0 and gamma^k) -> the (least, largest) reward
            a transition with that discount can carry.
    """

    def __init__(self, obs_low: np.ndarray, obs_high: np.ndarray, transitions: dict[float, tuple[float, float]]):
        self.obs_low, self.obs_high = _widened(np.asarray(obs_low, np.float64), np.asarray(obs_high, np.float64))
        merged: dict[float, tuple[float, float]] = {}  # keyed as the wire carries discounts (float32)
        for discount, (lo, hi) in transitions.items():
            key = float(np.float32(discount))
            old = merged.get(key, (lo, hi))
            merged[key] = (min(lo, old[0]), max(hi, old[1]))
        self.discounts = np.array(sorted(merged), dtype=np.float32)
        self._midpoints = (self.discounts[1:] + self.discounts[:-1]) / 2  # nearest discount = searchsorted
        bounds = np.array([merged[d] for d in sorted(merged)])  # (discounts, 2): least and largest reward
        self.reward_low, self.reward_high = _widened(bounds[:, 0], bounds[:, 1])
        self._checks = {"observation": self._observation, "nstep_reward": self._reward, "discount": self._discount}

    @classmethod
    def for_config(cls, config: Config, layout: ObservationLayout | None = None) -> Plausibility:
        """The ranges of a run of `config` (its observation layout by default the one its arena config gives):
        observations from `observation_bounds`, the rewards of each discount from every reward table the run
        plays with (the config's and the safety phase's) by `nstep_reward_bounds`."""
        arena = config.arena
        layout = layout or arena_layout(arena)
        low, high = observation_bounds(config, layout)
        return cls(low, high, nstep_reward_bounds(reward_tables(config), config.learner.discount, config.actor.n_step))

    def check(self, within: str, message: Any, name: str) -> None:
        """Raise WireError("implausible") unless field `name` of `message` lies in the range named `within`
        (``nstep_reward`` reads the message's ``discount`` too)."""
        self._checks[within](message, name)

    def _observation(self, message: Any, name: str) -> None:
        a = getattr(message, name)
        if a.shape[-1] != self.obs_low.shape[0]:
            raise WireError("shape", f"{name} has {a.shape[-1]} values per observation, "
                                     f"expected {self.obs_low.shape[0]}")
        if not a.size or ((a.min(axis=0) >= self.obs_low).all() and (a.max(axis=0) <= self.obs_high).all()):
            return  # per input, the least and largest values: two passes, no array of the observations' size
        row, col = np.argwhere((a < self.obs_low) | (a > self.obs_high))[0]
        raise WireError("implausible", f"{name}[{row}, {col}] = {a[row, col]:g} outside "
                                       f"[{self.obs_low[col]:g}, {self.obs_high[col]:g}]")

    def _nearest(self, discount: np.ndarray) -> np.ndarray:
        """The index of the allowed discount nearest to each one."""
        return np.searchsorted(self._midpoints, discount)

    def _reward(self, message: Any, name: str) -> None:
        reward, nearest = getattr(message, name), self._nearest(message.discount)
        low, high = self.reward_low[nearest], self.reward_high[nearest]  # by the transition's discount
        bad = (reward < low) | (reward > high)
        if bad.any():
            i = int(np.argmax(bad))
            raise WireError("implausible", f"{name}[{i}] = {reward[i]:g} with discount {message.discount[i]:g}: "
                                           f"outside the reward tables' [{low[i]:g}, {high[i]:g}]")

    def _discount(self, message: Any, name: str) -> None:
        a = getattr(message, name)
        off = np.abs(a - self.discounts[self._nearest(a)]) > DISCOUNT_TOLERANCE
        if off.any():
            raise WireError("implausible", f"{name} holds {a[np.argmax(off)]:g}, not one of 0 and gamma^k "
                                           f"({', '.join(f'{x:g}' for x in self.discounts)})")


# ---- arrays -----------------------------------------------------------------------------------


def pack_array(a: np.ndarray) -> dict:
    """``{"dtype", "shape", "data"}`` with C-contiguous little-endian raw bytes."""
    a = np.asarray(a)
    name = _DTYPE_NAMES.get(a.dtype)
    if name is None:
        if a.dtype.name not in ALLOWED_DTYPES:
            raise TypeError(f"dtype {a.dtype} cannot go on the wire; allowed: {', '.join(ALLOWED_DTYPES)}")
        a = a.astype(a.dtype.newbyteorder("<"))  # big-endian input
        name = a.dtype.name
    if not a.flags.c_contiguous:
        a = np.ascontiguousarray(a)
    return {"dtype": name, "shape": list(a.shape), "data": a.tobytes()}


def unpack_array(d: Any, dtype: str, name: str) -> np.ndarray:
    """One packed array of ``dtype`` as a read-only view into the payload (shape up to MAX_ARRAY_NDIM)."""
    if type(d) is not dict or d.keys() != {"dtype", "shape", "data"}:
        raise WireError("field", f"{name} must be an array map with keys dtype, shape, data")
    dt, shp, data = d["dtype"], d["shape"], d["data"]
    if type(dt) is not str or dt != dtype:
        raise WireError("dtype", f"{name} has dtype {str(dt)[:32]!r}; allowed: {dtype}")
    if type(shp) is not list or len(shp) > MAX_ARRAY_NDIM:
        raise WireError("shape", f"{name} has an invalid shape {str(shp)[:64]}")
    for n in shp:
        if type(n) is not int or n < 0:
            raise WireError("shape", f"{name} has an invalid shape {str(shp)[:64]}")
    if type(data) is not bytes:
        raise WireError("field", f"{name}.data must be bytes")
    np_dtype = _WIRE_DTYPES[dt]
    need = math.prod(shp) * np_dtype.itemsize
    if need != len(data):
        raise WireError("shape", f"{name} has {len(data)} bytes, shape {tuple(shp)} x {dt} needs {need}")
    a = np.frombuffer(data, dtype=np_dtype).reshape(shp)
    if dt == "bool" and a.size and a.view(np.uint8).max() > 1:
        raise WireError("field", f"{name} holds bytes other than 0 and 1")
    return a


# ---- the declaration --------------------------------------------------------------------------

TYPE_OF: dict[str, type] = {}  # kind -> message type
KIND_OF: dict[type, str] = {}  # message type -> kind
_SPECS: dict[type, tuple[tuple[str, Any], ...]] = {}  # message type -> ((field name, spec), ...)
_KEYS: dict[type, frozenset] = {}  # message type -> its exact key set when nested in another message
_TOP_KEYS: dict[type, frozenset] = {}  # message type -> its exact key set as a whole message
_WITHIN: dict[type, tuple[tuple[str, str], ...]] = {}  # message type -> ((field name, its `within`), ...)
_HEADER = frozenset(("v", "kind", "run"))


def message(cls: type) -> type:
    """Register a dataclass as a wire message: kind = snake-case class name, specs from annotations.

    A message may define ``check(self)`` for rules between fields; it runs after the fields decode.
    """
    cls = dataclass(cls)
    hints = typing.get_type_hints(cls, include_extras=True)
    specs = []
    for f in dataclasses.fields(cls):
        meta = getattr(hints[f.name], "__metadata__", ())
        if len(meta) != 1:
            raise TypeError(f"{cls.__name__}.{f.name} needs Annotated[type, <one field spec>]")
        specs.append((f.name, meta[0]))
    kind = re.sub(r"(?<!^)(?=[A-Z])", "_", cls.__name__).lower()
    TYPE_OF[kind], KIND_OF[cls] = cls, kind
    _SPECS[cls] = tuple(specs)
    _KEYS[cls] = frozenset(name for name, _ in specs)
    _TOP_KEYS[cls] = _KEYS[cls] | _HEADER
    _WITHIN[cls] = tuple((name, spec.within) for name, spec in specs if getattr(spec, "within", None))
    return cls


@message
class Chunk:
    """One env's contiguous segment of n-step transitions (the chunk table in the module doc).

    `actors.nstep.NStepBuilder` builds it with ``actor=""``, ``seq=0``, ``weights_version=-1``,
    ``incarnation=""`` and no ``priority``; `actors.sender.ChunkSender.submit` stamps the first four,
    the actor (`actors.priority`) the priorities when the replay is prioritized.
    """

    actor: Annotated[str, Str(nonempty=True)]
    seq: Annotated[int, Int()]
    weights_version: Annotated[int, Int(lo=-1)]
    obs: Annotated[np.ndarray, Array("float32", (M, D), within="observation")]
    obs_index: Annotated[np.ndarray, Array("int32", (K,), lo=0, below=M)]
    next_obs_index: Annotated[np.ndarray, Array("int32", (K,), lo=0, below=M)]
    action: Annotated[np.ndarray, Array("int64", (K,), lo=0, hi=NUM_ACTIONS - 1)]
    reward: Annotated[np.ndarray, Array("float32", (K,), within="nstep_reward")]
    discount: Annotated[np.ndarray, Array("float32", (K,), lo=0.0, hi=1.0, within="discount")]
    incarnation: Annotated[str, Str(MAX_ZID_CHARS)] = ""
    priority: Annotated[np.ndarray, Array("float32", None, lo=0.0, hi=MAX_PRIORITY)] = dataclasses.field(
        default_factory=lambda: np.zeros(0, np.float32))

    def check(self) -> None:
        m, k = self.obs.shape[0], self.obs_index.shape[0]
        if m > k + MAX_CHUNK_EXTRA_OBS:
            raise WireError("size", f"chunk has {m} observations for {k} transitions")
        if self.priority.shape not in ((0,), (k,)):
            raise WireError("shape", f"priority has shape {self.priority.shape}, expected (K,) = ({k},) or (0,)")
        if not _ZID.fullmatch(self.incarnation):
            raise WireError("field", f"incarnation {self.incarnation[:40]!r} is not a zenoh id (1-32 hex digits)")


@message
class Ack:
    """Reply to a chunk: ``status`` is "stored", "duplicate" or "rejected" (with a ``reason``).

    ``hold_s`` > 0: the chunk is in, but the actor's inserts run ahead of the learner's sampling
    (`replay.limit_inserts`, replay/limiter.py): it waits this long before it submits its next chunk.
    """

    actor: Annotated[str, Str(nonempty=True)]
    seq: Annotated[int, Int()]
    status: Annotated[str, Str(allowed=ACK_STATUSES)]
    reason: Annotated[str, Str(MAX_REASON_CHARS)] = ""
    hold_s: Annotated[float, Float(0.0, MAX_HOLD_S)] = 0.0


@message
class SampleRequest:
    """The learner asks for ``num_batches`` batches of ``batch_size`` transitions."""

    batch_size: Annotated[int, Int(1, MAX_BATCH_SIZE)]
    num_batches: Annotated[int, Int(1, MAX_NUM_BATCHES)]
    request_id: Annotated[int, Int()]


@message
class Batch:
    """B transitions drawn from the replay (uniformly, or by priority); fields as in a chunk,
    observations gathered, plus each one's insert position and importance-sampling weight."""

    obs: Annotated[np.ndarray, Array("float32", (B, D), within="observation")]
    action: Annotated[np.ndarray, Array("int64", (B,), lo=0, hi=NUM_ACTIONS - 1)]
    reward: Annotated[np.ndarray, Array("float32", (B,), within="nstep_reward")]
    discount: Annotated[np.ndarray, Array("float32", (B,), lo=0.0, hi=1.0, within="discount")]
    next_obs: Annotated[np.ndarray, Array("float32", (B, D), within="observation")]
    index: Annotated[np.ndarray, Array("int64", (B,), lo=0)]
    weight: Annotated[np.ndarray, Array("float32", (B,), lo=0.0, hi=1.0)]


@message
class PriorityUpdate:
    """The learner's new |TD error| of transitions it trained on (`replay/priorities`, prioritized replay)."""

    index: Annotated[np.ndarray, Array("int64", (P,), lo=0)]
    priority: Annotated[np.ndarray, Array("float32", (P,), lo=0.0, hi=MAX_PRIORITY)]


@message
class Batches:
    """Reply to a `SampleRequest`: status "ok" with batches, or "wait" (empty, with a reason)."""

    request_id: Annotated[int, Int()]
    status: Annotated[str, Str(allowed=BATCHES_STATUSES)]
    batches: Annotated[list[Batch], ListOf(Batch, MAX_NUM_BATCHES)]
    reason: Annotated[str, Str(MAX_REASON_CHARS)] = ""

    def check(self) -> None:
        if self.status == "wait" and self.batches:
            raise WireError("field", "a 'wait' reply carries no batches")


@message
class Weights:
    """A versioned network: ``state`` maps torch state-dict names to float32 arrays."""

    version: Annotated[int, Int()]
    epsilon: Annotated[float, Float(0.0, 1.0)]
    env_steps: Annotated[int, Int()]
    layout: Annotated[str, Str(nonempty=True)]
    hidden: Annotated[list[int], IntList(1, MAX_HIDDEN_WIDTH, MAX_HIDDEN_LAYERS)]
    state: Annotated[dict[str, np.ndarray], ArrayMap("float32", MAX_WEIGHT_ARRAYS, MAX_WEIGHT_ELEMENTS)]


@message
class EpisodeResult:
    """One finished episode of one env of one actor."""

    actor: Annotated[str, Str(nonempty=True)]
    env: Annotated[int, Int()]
    episode_return: Annotated[float, Float()]
    length: Annotated[int, Int()]
    success: Annotated[bool, Bool()]
    collisions: Annotated[int, Int()]
    timeout: Annotated[bool, Bool()]
    human_violations: Annotated[int, Int()]
    robot_violations: Annotated[int, Int()]
    weights_version: Annotated[int, Int(lo=-1)]
    stage: Annotated[str, Str()]
    phase: Annotated[int, Int()] = 0  # the index of the run's phase (`Phase.index`) it was played in


@message
class Episodes:
    """Episode results an actor publishes together."""

    actor: Annotated[str, Str(nonempty=True)]
    results: Annotated[list[EpisodeResult], ListOf(EpisodeResult, MAX_EPISODES_PER_MESSAGE)]


@message
class ReplayStats:
    """What the replay service publishes once a second; rates are per second."""

    size: Annotated[int, Int()]
    inserted: Annotated[int, Int()]
    sampled: Annotated[int, Int()]
    insert_rate: Annotated[float, Float(0.0)]
    sample_rate: Annotated[float, Float(0.0)]
    duplicates: Annotated[int, Int()]
    rejected: Annotated[int, Int()]
    capacity: Annotated[int, Int()]
    priorities_applied: Annotated[int, Int()] = 0  # priorities the learner sent that the replay applied
    priorities_stale: Annotated[int, Int()] = 0  # dropped: their transition was overwritten since it was sampled
    holds: Annotated[int, Int()] = 0  # acks that held an actor back (replay.limit_inserts)


@message
class ActorStats:
    """What an actor publishes once a second."""

    actor: Annotated[str, Str(nonempty=True)]
    env_steps: Annotated[int, Int()]
    steps_per_s: Annotated[float, Float(0.0)]
    weights_version: Annotated[int, Int(lo=-1)]
    chunks_sent: Annotated[int, Int()]
    chunks_acked: Annotated[int, Int()]
    chunks_resent: Annotated[int, Int()]
    unacked: Annotated[int, Int()]
    rejected: Annotated[int, Int()]


@message
class Control:
    """A command to every process of the run; only "stop" today."""

    command: Annotated[str, Str(allowed=CONTROL_COMMANDS)]


@message
class Phase:
    """The run's current phase, for the actors: its stage, reward overrides and env seed.

    ``rewards`` maps float fields of `common.config.RewardConfig` to the values this phase uses.
    """

    index: Annotated[int, Int()]
    stage: Annotated[str, Str(allowed=STAGES)]
    rewards: Annotated[dict[str, float], FloatMap(PHASE_REWARD_FIELDS, MAX_REWARD_OVERRIDES)]
    seed: Annotated[int, Int()]


# ---- encoding and decoding --------------------------------------------------------------------

_encoder = msgspec.msgpack.Encoder()
_decoder = msgspec.msgpack.Decoder()


def _encode_fields(msg: Any) -> dict:
    return {name: spec.encode(getattr(msg, name)) for name, spec in _SPECS[type(msg)]}


def _decode_fields(t: type, m: Any, obs_size: int | None, keys: dict[type, frozenset] = _KEYS, *,
                   plausible: Plausibility | None = None) -> Any:
    """A `t` from the map ``m`` (exactly the key set ``keys[t]``), every field validated (and, given
    ``plausible``, every field that names a range checked against it)."""
    expected = keys[t]
    if type(m) is not dict:
        raise WireError("field", f"{KIND_OF[t]} must be a map")
    if m.keys() != expected:
        missing = sorted(expected - m.keys())
        extra = sorted(str(k) for k in m.keys() - expected)
        raise WireError("field", f"{KIND_OF[t]}: missing keys {missing}, unexpected keys {extra}")
    dims: dict = {} if obs_size is None else {D: obs_size}
    if plausible is not None:
        dims[_PLAUSIBLE] = plausible
    msg = t(*[spec.decode(m[name], name, dims) for name, spec in _SPECS[t]])
    check = getattr(msg, "check", None)
    if check is not None:
        check()
    if plausible is not None:
        for name, within in _WITHIN[t]:
            plausible.check(within, msg, name)
    return msg


def encode(msg: Any, run: str) -> bytes:
    """Serialize one message of the run ``run`` (any message type of this module) to msgpack bytes."""
    kind = KIND_OF.get(type(msg))
    if kind is None:
        raise TypeError(f"{type(msg).__name__} is not a wire message; known: {', '.join(TYPE_OF)}")
    body = {"v": SCHEMA_VERSION, "kind": kind, "run": run}
    body.update(_encode_fields(msg))
    return _encoder.encode(body)


def decode(
    payload: bytes | bytearray | memoryview | Any,
    expected: type | tuple[type, ...],
    run: str,
    *,
    obs_size: int | None = None,
    plausible: Plausibility | None = None,
    max_bytes: int = MAX_MESSAGE_BYTES,
) -> Any:
    """Validate and decode one message of a kind in ``expected`` from the run ``run``.

    ``payload`` may also be a ``zenoh.ZBytes`` (``sample.payload``), checked for size before copying.
    ``obs_size``: when given, observations (chunk, batch) must have exactly this many values.
    ``plausible``: when given, the fields that name a range must lie in it (reason ``implausible``).
    Raises `WireError` (with ``reason``) for anything malformed; never anything else.
    """
    kinds = expected if isinstance(expected, tuple) else (expected,)
    try:
        n = payload.nbytes if isinstance(payload, memoryview) else len(payload)
    except TypeError:
        raise WireError("bad_msgpack", f"payload is a {type(payload).__name__}, not bytes") from None
    if n > max_bytes:
        raise WireError("size", f"payload of {n} bytes exceeds {max_bytes}")
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        if not hasattr(payload, "to_bytes"):  # zenoh.ZBytes has to_bytes(); anything else is not a payload
            raise WireError("bad_msgpack", f"payload is a {type(payload).__name__}, not bytes")
        payload = payload.to_bytes()
    try:
        m = _decoder.decode(payload)
    except Exception as e:  # DecodeError, and RecursionError for absurdly nested input
        raise WireError("bad_msgpack", f"{type(e).__name__}: {str(e)[:200]}") from None
    if type(m) is not dict:
        raise WireError("bad_msgpack", f"message is a {type(m).__name__}, not a map")
    v = m.get("v")
    if type(v) is not int or v != SCHEMA_VERSION:
        raise WireError("version", f"schema version {str(v)[:32]!r}, this build speaks {SCHEMA_VERSION}")
    kind = m.get("kind")
    t = TYPE_OF.get(kind) if type(kind) is str else None
    if t is None or t not in kinds:
        want = ", ".join(KIND_OF.get(k, str(k)) for k in kinds)
        raise WireError("kind", f"kind {str(kind)[:64]!r}, expected {want}")
    r = m.get("run")
    if type(r) is not str or r != run:
        raise WireError("run", f"message of run {str(r)[:130]!r}, this is run {run!r}")
    try:
        return _decode_fields(t, m, obs_size, _TOP_KEYS, plausible=plausible)
    except WireError:
        raise
    except Exception as e:  # defensive: a validator bug must still not crash a receiver
        raise WireError("field", f"{kind}: {type(e).__name__}: {str(e)[:200]}") from None
