"""The training wire format: versioned msgpack messages with strictly validated numpy arrays.

Every message is one msgpack map ``{"v": SCHEMA_VERSION, "kind": <kind>, "run": <run id>, ...fields}``.
Arrays travel as ``{"dtype": "float32", "shape": [M, D], "data": <raw little-endian bytes>}`` and are
decoded with ``np.frombuffer`` (no per-element Python, no pickle anywhere).

``decode`` trusts nothing: it checks the payload size before unpacking, then the schema version, the
kind, the run id, the exact key set, every field's type and range, every array's dtype, shape, byte
length and finiteness, and the consistency between arrays (e.g. chunk indices inside the chunk's
observations). Any violation raises `WireError` whose ``reason`` is one short machine-readable word:

| reason        | meaning                                                                  |
|---------------|--------------------------------------------------------------------------|
| `bad_msgpack` | not msgpack, truncated, trailing bytes, or not a map                     |
| `version`     | missing or different schema version                                      |
| `run`         | missing run id, or another run's message                                 |
| `kind`        | unknown kind, or not one of the kinds the receiver expects               |
| `field`       | missing/extra key, wrong type (bool is not int), value out of its range  |
| `dtype`       | array dtype not the allowed one                                          |
| `shape`       | array shape wrong or inconsistent with the other arrays                  |
| `nonfinite`   | NaN or infinity in a float field or array                                |
| `size`        | payload, string, list or array larger than its limit                     |

Decoded arrays are read-only views into the received payload (zero copy); copy them
(``np.array(x)``) where a writable array is needed, e.g. before ``torch.from_numpy``.

Receivers catch `WireError`, count it by reason, log it and drop the message; they never crash.
"""

from __future__ import annotations

import dataclasses
import math
import re
import typing
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

from common.arena.actions import NUM_ACTIONS
from common.config import STAGES, RewardConfig

SCHEMA_VERSION = 1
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
MAX_ARRAY_NDIM = 8
MAX_INT = 2**63 - 1

# Array dtypes that may appear on the wire at all (allow-list); each field narrows it further.
ALLOWED_DTYPES = ("float32", "float64", "int32", "int64", "uint8", "bool")
# numpy dtype (little-endian) -> wire name, for the encode fast path; and wire name -> decode dtype
_WIRE_DTYPES = {name: np.dtype(name).newbyteorder("<") for name in ALLOWED_DTYPES}
_DTYPE_NAMES = {dt: name for name, dt in _WIRE_DTYPES.items()}


class WireError(ValueError):
    """A message that must be dropped. ``reason`` is a short machine-readable word (see module doc)."""

    def __init__(self, reason: str, message: str):
        super().__init__(f"{reason}: {message}")
        self.reason = reason


# ---- messages ---------------------------------------------------------------------------------


@dataclass
class Chunk:
    """One env's contiguous segment of n-step transitions; each observation is stored once.

    Fields: ``obs`` (M, D) float32; per transition (K of them) ``obs_index``/``next_obs_index`` (K,)
    int32 into ``obs``, ``action`` (K,) int64, ``reward`` (K,) float32 (discounted n-step sum),
    ``discount`` (K,) float32 (gamma^n, 0 where the episode terminated within the n steps).
    ``seq`` counts chunks per actor from 0 (dedup key with ``actor``); ``weights_version`` is the
    version the actor acted with (-1 = initial random weights).
    """

    actor: str
    seq: int
    weights_version: int
    obs: np.ndarray
    obs_index: np.ndarray
    next_obs_index: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    discount: np.ndarray


@dataclass
class Ack:
    """Reply to a chunk: ``status`` is "stored", "duplicate" or "rejected" (with a ``reason``)."""

    actor: str
    seq: int
    status: str
    reason: str = ""


@dataclass
class SampleRequest:
    """The learner asks for ``num_batches`` batches of ``batch_size`` transitions."""

    batch_size: int
    num_batches: int
    request_id: int


@dataclass
class Batch:
    """B sampled transitions; ``indices`` are buffer slots, ``is_weight`` importance weights (ones if uniform)."""

    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    discount: np.ndarray
    next_obs: np.ndarray
    indices: np.ndarray
    is_weight: np.ndarray


@dataclass
class Batches:
    """Reply to a `SampleRequest`: status "ok" with batches, or "wait" (empty, with a reason)."""

    request_id: int
    status: str
    batches: list[Batch]
    reason: str = ""


@dataclass
class Weights:
    """A versioned network: ``state`` maps torch state-dict names to float32 arrays."""

    version: int
    epsilon: float
    env_steps: int
    layout: str
    hidden: list[int]
    state: dict[str, np.ndarray]


@dataclass
class EpisodeResult:
    """One finished episode of one env of one actor."""

    actor: str
    env: int
    episode_return: float
    length: int
    success: bool
    collisions: int
    timeout: bool
    human_violations: int
    robot_violations: int
    weights_version: int
    stage: str
    phase: int = 0  # the index of the run's phase (`Phase.index`) the episode was played in


@dataclass
class Episodes:
    """Episode results an actor publishes together."""

    actor: str
    results: list[EpisodeResult]


@dataclass
class ReplayStats:
    """What the replay service publishes once a second; rates are per second."""

    size: int
    inserted: int
    sampled: int
    insert_rate: float
    sample_rate: float
    duplicates: int
    rejected: int
    capacity: int


@dataclass
class ActorStats:
    """What an actor publishes once a second."""

    actor: str
    env_steps: int
    steps_per_s: float
    weights_version: int
    chunks_sent: int
    chunks_acked: int
    chunks_resent: int
    unacked: int
    rejected: int


@dataclass
class Control:
    """A command to every process of the run; only "stop" today."""

    command: str


@dataclass
class Phase:
    """The run's current phase, from the learner to every actor (`control/phase`).

    Fields: ``index`` (>= 0) numbers the phases of the run's schedule; ``stage`` is the arena stage to
    play; ``rewards`` maps `RewardConfig` float field names to the values that replace the config's
    for this phase (finite numbers; empty = the config's own); ``seed`` (>= 0) is the run's seed of the
    phase, from which each actor derives its env seed (actors/actor.py `phase_seed`).
    """

    index: int
    stage: str
    rewards: dict[str, float]
    seed: int


CONTROL_COMMANDS = ("stop",)
ACK_STATUSES = ("stored", "duplicate", "rejected")
# The reward values a phase may override: RewardConfig's float fields (not violation_penalty, a mode).
PHASE_REWARD_FIELDS = tuple(f.name for f in dataclasses.fields(RewardConfig)
                            if typing.get_type_hints(RewardConfig)[f.name] is float)
BATCHES_STATUSES = ("ok", "wait")


def _snake(name: str) -> str:
    return re.sub(r"(?<!^)(?=[A-Z])", "_", name).lower()


MESSAGE_TYPES: tuple[type, ...] = (
    Chunk, Ack, SampleRequest, Batch, Batches, Weights, EpisodeResult, Episodes, ReplayStats, ActorStats, Control,
    Phase,
)
KIND_OF: dict[type, str] = {t: _snake(t.__name__) for t in MESSAGE_TYPES}  # Chunk -> "chunk", ...
TYPE_OF: dict[str, type] = {k: t for t, k in KIND_OF.items()}
_FIELD_NAMES: dict[type, tuple[str, ...]] = {t: tuple(f.name for f in dataclasses.fields(t)) for t in MESSAGE_TYPES}
_HEADER = frozenset(("v", "kind", "run"))
_TOP_KEYS: dict[type, frozenset] = {t: frozenset(names) | _HEADER for t, names in _FIELD_NAMES.items()}
_NESTED_KEYS: dict[type, frozenset] = {t: frozenset(names) for t, names in _FIELD_NAMES.items()}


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


def unpack_array(d: Any, *, dtype: str | tuple[str, ...], shape: tuple | None, name: str) -> np.ndarray:
    """Validate and decode one packed array (a read-only view into the payload).

    ``dtype``: the allowed dtype name(s); ``shape``: expected shape, ``None`` in a dimension = any
    length, ``shape=None`` = any shape up to MAX_ARRAY_NDIM dimensions. Float arrays must be finite.
    """
    if type(d) is not dict or d.keys() != {"dtype", "shape", "data"}:
        raise WireError("field", f"{name} must be an array map with keys dtype, shape, data")
    dt, shp, data = d["dtype"], d["shape"], d["data"]
    allowed = (dtype,) if isinstance(dtype, str) else dtype
    if type(dt) is not str or dt not in allowed or dt not in ALLOWED_DTYPES:
        raise WireError("dtype", f"{name} has dtype {dt!r}; allowed: {', '.join(allowed)}")
    if type(shp) is not list or len(shp) > MAX_ARRAY_NDIM:
        raise WireError("shape", f"{name} has an invalid shape {str(shp)[:64]}")
    count = 1
    for n in shp:
        if type(n) is not int or n < 0:
            raise WireError("shape", f"{name} has an invalid shape {str(shp)[:64]}")
        count *= n
    if shape is not None:
        ok = len(shp) == len(shape)
        if ok:
            for e, n in zip(shape, shp, strict=True):
                if e is not None and e != n:
                    ok = False
        if not ok:
            want = "(" + ", ".join("*" if e is None else str(e) for e in shape) + ")"
            raise WireError("shape", f"{name} has shape {tuple(shp)}, expected {want}")
    if type(data) is not bytes:
        raise WireError("field", f"{name}.data must be bytes")
    np_dtype = _WIRE_DTYPES[dt]
    if count * np_dtype.itemsize != len(data):
        need = count * np_dtype.itemsize
        raise WireError("shape", f"{name} has {len(data)} bytes, shape {tuple(shp)} x {dt} needs {need}")
    a = np.frombuffer(data, dtype=np_dtype).reshape(shp)
    if dt in ("float32", "float64"):
        if count and not np.isfinite(a).all():
            raise WireError("nonfinite", f"{name} contains NaN or infinity")
    elif dt == "bool" and count and a.view(np.uint8).max() > 1:
        raise WireError("field", f"{name} holds bytes other than 0 and 1")
    return a


# ---- scalar field checks ----------------------------------------------------------------------


def _int(m: dict, key: str, lo: int = 0, hi: int = MAX_INT) -> int:
    v = m[key]
    if type(v) is not int:
        raise WireError("field", f"{key} must be an integer, got {type(v).__name__}")
    if not lo <= v <= hi:
        raise WireError("field", f"{key}={v} outside [{lo}, {hi}]")
    return v


def _float(m: dict, key: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    v = m[key]
    if type(v) is int:
        v = float(v)
    if type(v) is not float:
        raise WireError("field", f"{key} must be a number, got {type(v).__name__}")
    if not math.isfinite(v):
        raise WireError("nonfinite", f"{key} is {v}")
    if not lo <= v <= hi:
        raise WireError("field", f"{key}={v} outside [{lo}, {hi}]")
    return v


def _bool(m: dict, key: str) -> bool:
    v = m[key]
    if type(v) is not bool:
        raise WireError("field", f"{key} must be a boolean, got {type(v).__name__}")
    return v


def _str(m: dict, key: str, max_chars: int = MAX_ID_CHARS, allowed: tuple[str, ...] | None = None,
         nonempty: bool = False) -> str:
    v = m[key]
    if type(v) is not str:
        raise WireError("field", f"{key} must be a string, got {type(v).__name__}")
    if len(v) > max_chars:
        raise WireError("size", f"{key} has {len(v)} characters, at most {max_chars} allowed")
    if nonempty and not v:
        raise WireError("field", f"{key} must not be empty")
    if allowed is not None and v not in allowed:
        raise WireError("field", f"{key}={v!r}; allowed: {', '.join(allowed)}")
    return v


def _keys(m: Any, expected: frozenset, what: str) -> dict:
    if type(m) is not dict:
        raise WireError("field", f"{what} must be a map")
    if m.keys() != expected:
        missing = sorted(expected - m.keys())
        extra = sorted(str(k) for k in m.keys() - expected)
        raise WireError("field", f"{what}: missing keys {missing}, unexpected keys {extra}")
    return m


def _list(m: dict, key: str, max_len: int) -> list:
    v = m[key]
    if type(v) is not list:
        raise WireError("field", f"{key} must be a list, got {type(v).__name__}")
    if len(v) > max_len:
        raise WireError("size", f"{key} has {len(v)} entries, at most {max_len} allowed")
    return v


def _check_range(a: np.ndarray, lo: float, hi: float, name: str) -> None:
    if a.size and (a.min() < lo or a.max() > hi):
        raise WireError("field", f"{name} has values outside [{lo}, {hi}]")


# ---- per-kind decoders (m has exactly the right keys) -----------------------------------------


def _dec_chunk(m: dict, obs_size: int | None) -> Chunk:
    actor = _str(m, "actor", nonempty=True)
    seq = _int(m, "seq")
    wv = _int(m, "weights_version", lo=-1)
    obs = unpack_array(m["obs"], dtype="float32", shape=(None, None), name="obs")
    mm, d = obs.shape
    if d == 0 or d > MAX_OBS_SIZE or (obs_size is not None and d != obs_size):
        raise WireError("shape", f"obs has {d} values per observation, expected {obs_size or f'1..{MAX_OBS_SIZE}'}")
    obs_index = unpack_array(m["obs_index"], dtype="int32", shape=(None,), name="obs_index")
    k = obs_index.shape[0]
    if k == 0:
        raise WireError("shape", "chunk has no transitions")
    if k > MAX_CHUNK_TRANSITIONS:
        raise WireError("size", f"chunk has {k} transitions, at most {MAX_CHUNK_TRANSITIONS} allowed")
    if mm > k + MAX_CHUNK_EXTRA_OBS:
        raise WireError("size", f"chunk has {mm} observations for {k} transitions")
    next_obs_index = unpack_array(m["next_obs_index"], dtype="int32", shape=(k,), name="next_obs_index")
    action = unpack_array(m["action"], dtype="int64", shape=(k,), name="action")
    reward = unpack_array(m["reward"], dtype="float32", shape=(k,), name="reward")
    discount = unpack_array(m["discount"], dtype="float32", shape=(k,), name="discount")
    _check_range(obs_index, 0, mm - 1, "obs_index")
    _check_range(next_obs_index, 0, mm - 1, "next_obs_index")
    _check_range(action, 0, NUM_ACTIONS - 1, "action")
    _check_range(discount, 0.0, 1.0, "discount")
    return Chunk(actor, seq, wv, obs, obs_index, next_obs_index, action, reward, discount)


def _dec_ack(m: dict, obs_size: int | None) -> Ack:
    return Ack(_str(m, "actor", nonempty=True), _int(m, "seq"), _str(m, "status", allowed=ACK_STATUSES),
               _str(m, "reason", max_chars=MAX_REASON_CHARS))


def _dec_sample_request(m: dict, obs_size: int | None) -> SampleRequest:
    return SampleRequest(_int(m, "batch_size", 1, MAX_BATCH_SIZE), _int(m, "num_batches", 1, MAX_NUM_BATCHES),
                         _int(m, "request_id"))


def _dec_batch(m: dict, obs_size: int | None) -> Batch:
    obs = unpack_array(m["obs"], dtype="float32", shape=(None, obs_size), name="obs")
    b, d = obs.shape
    if b == 0 or b > MAX_BATCH_SIZE or d == 0 or d > MAX_OBS_SIZE:
        raise WireError("shape", f"batch obs has shape {obs.shape}")
    action = unpack_array(m["action"], dtype="int64", shape=(b,), name="action")
    reward = unpack_array(m["reward"], dtype="float32", shape=(b,), name="reward")
    discount = unpack_array(m["discount"], dtype="float32", shape=(b,), name="discount")
    next_obs = unpack_array(m["next_obs"], dtype="float32", shape=(b, d), name="next_obs")
    indices = unpack_array(m["indices"], dtype="int64", shape=(b,), name="indices")
    is_weight = unpack_array(m["is_weight"], dtype="float32", shape=(b,), name="is_weight")
    _check_range(action, 0, NUM_ACTIONS - 1, "action")
    _check_range(discount, 0.0, 1.0, "discount")
    _check_range(indices, 0, MAX_INT, "indices")
    _check_range(is_weight, 0.0, math.inf, "is_weight")
    return Batch(obs, action, reward, discount, next_obs, indices, is_weight)


def _dec_batches(m: dict, obs_size: int | None) -> Batches:
    request_id = _int(m, "request_id")
    status = _str(m, "status", allowed=BATCHES_STATUSES)
    raw = _list(m, "batches", MAX_NUM_BATCHES)
    if status == "wait" and raw:
        raise WireError("field", "a 'wait' reply carries no batches")
    batches = [_dec_batch(_keys(x, _NESTED_KEYS[Batch], "batch"), obs_size) for x in raw]
    return Batches(request_id, status, batches, _str(m, "reason", max_chars=MAX_REASON_CHARS))


def _dec_weights(m: dict, obs_size: int | None) -> Weights:
    version = _int(m, "version")
    epsilon = _float(m, "epsilon", 0.0, 1.0)
    env_steps = _int(m, "env_steps")
    layout = _str(m, "layout", nonempty=True)
    hidden_raw = _list(m, "hidden", MAX_HIDDEN_LAYERS)
    if any(type(h) is not int or not 1 <= h <= MAX_HIDDEN_WIDTH for h in hidden_raw):
        raise WireError("field", f"hidden must be widths in 1..{MAX_HIDDEN_WIDTH}, got {hidden_raw!r}")
    state_raw = m["state"]
    if type(state_raw) is not dict:
        raise WireError("field", "state must be a map of name -> array")
    if len(state_raw) > MAX_WEIGHT_ARRAYS:
        raise WireError("size", f"state has {len(state_raw)} arrays, at most {MAX_WEIGHT_ARRAYS} allowed")
    state: dict[str, np.ndarray] = {}
    total = 0
    for name, packed in state_raw.items():
        if type(name) is not str or not name or len(name) > MAX_WEIGHT_NAME_CHARS:
            raise WireError("field", f"state name {str(name)[:64]!r} must be 1..{MAX_WEIGHT_NAME_CHARS} characters")
        a = unpack_array(packed, dtype="float32", shape=None, name=f"state[{name}]")
        total += a.size
        if total > MAX_WEIGHT_ELEMENTS:
            raise WireError("size", f"weights hold more than {MAX_WEIGHT_ELEMENTS} elements")
        state[name] = a
    return Weights(version, epsilon, env_steps, layout, list(hidden_raw), state)


def _dec_episode_result(m: dict, obs_size: int | None) -> EpisodeResult:
    return EpisodeResult(
        actor=_str(m, "actor", nonempty=True), env=_int(m, "env"), episode_return=_float(m, "episode_return"),
        length=_int(m, "length"), success=_bool(m, "success"), collisions=_int(m, "collisions"),
        timeout=_bool(m, "timeout"), human_violations=_int(m, "human_violations"),
        robot_violations=_int(m, "robot_violations"), weights_version=_int(m, "weights_version", lo=-1),
        stage=_str(m, "stage"), phase=_int(m, "phase"),
    )


def _dec_episodes(m: dict, obs_size: int | None) -> Episodes:
    actor = _str(m, "actor", nonempty=True)
    raw = _list(m, "results", MAX_EPISODES_PER_MESSAGE)
    results = [_dec_episode_result(_keys(x, _NESTED_KEYS[EpisodeResult], "episode result"), None) for x in raw]
    return Episodes(actor, results)


def _dec_replay_stats(m: dict, obs_size: int | None) -> ReplayStats:
    return ReplayStats(
        size=_int(m, "size"), inserted=_int(m, "inserted"), sampled=_int(m, "sampled"),
        insert_rate=_float(m, "insert_rate", 0.0), sample_rate=_float(m, "sample_rate", 0.0),
        duplicates=_int(m, "duplicates"), rejected=_int(m, "rejected"), capacity=_int(m, "capacity"),
    )


def _dec_actor_stats(m: dict, obs_size: int | None) -> ActorStats:
    return ActorStats(
        actor=_str(m, "actor", nonempty=True), env_steps=_int(m, "env_steps"),
        steps_per_s=_float(m, "steps_per_s", 0.0), weights_version=_int(m, "weights_version", lo=-1),
        chunks_sent=_int(m, "chunks_sent"), chunks_acked=_int(m, "chunks_acked"),
        chunks_resent=_int(m, "chunks_resent"), unacked=_int(m, "unacked"), rejected=_int(m, "rejected"),
    )


def _dec_control(m: dict, obs_size: int | None) -> Control:
    return Control(_str(m, "command", allowed=CONTROL_COMMANDS))


def _dec_phase(m: dict, obs_size: int | None) -> Phase:
    index = _int(m, "index")
    stage = _str(m, "stage", allowed=STAGES)
    raw = m["rewards"]
    if type(raw) is not dict:
        raise WireError("field", "rewards must be a map of RewardConfig field -> number")
    if len(raw) > len(PHASE_REWARD_FIELDS):
        raise WireError("size", f"rewards has {len(raw)} entries, at most {len(PHASE_REWARD_FIELDS)} allowed")
    unknown = sorted(str(k)[:64] for k in raw if k not in PHASE_REWARD_FIELDS)
    if unknown:
        raise WireError("field", f"rewards: unknown fields {unknown}; allowed: {', '.join(PHASE_REWARD_FIELDS)}")
    rewards = {name: _float(raw, name) for name in raw}
    return Phase(index, stage, rewards, _int(m, "seed"))


_DECODERS = {
    Chunk: _dec_chunk, Ack: _dec_ack, SampleRequest: _dec_sample_request, Batch: _dec_batch,
    Batches: _dec_batches, Weights: _dec_weights, EpisodeResult: _dec_episode_result, Episodes: _dec_episodes,
    ReplayStats: _dec_replay_stats, ActorStats: _dec_actor_stats, Control: _dec_control, Phase: _dec_phase,
}

# ---- encoding ---------------------------------------------------------------------------------

# Array fields and the dtype they are converted to on encode (a no-op when already right).
_ARRAY_DTYPES: dict[type, dict[str, str]] = {
    Chunk: {"obs": "float32", "obs_index": "int32", "next_obs_index": "int32", "action": "int64",
            "reward": "float32", "discount": "float32"},
    Batch: {"obs": "float32", "action": "int64", "reward": "float32", "discount": "float32",
            "next_obs": "float32", "indices": "int64", "is_weight": "float32"},
}
_FLOAT_FIELDS = {"epsilon", "episode_return", "insert_rate", "sample_rate", "steps_per_s"}


def _fields_to_map(msg: Any) -> dict:
    t = type(msg)
    arrays = _ARRAY_DTYPES.get(t, {})
    out: dict[str, Any] = {}
    for name in _FIELD_NAMES[t]:
        v = getattr(msg, name)
        if name in arrays:
            v = pack_array(np.asarray(v, dtype=arrays[name]))
        elif name in _FLOAT_FIELDS:
            v = float(v)
        elif isinstance(v, np.integer):
            v = int(v)
        elif isinstance(v, np.bool_):
            v = bool(v)
        elif t is Weights and name == "state":
            v = {str(k): pack_array(np.asarray(a, dtype=np.float32)) for k, a in v.items()}
        elif t is Weights and name == "hidden":
            v = [int(h) for h in v]
        elif t is Batches and name == "batches":
            v = [_fields_to_map(b) for b in v]
        elif t is Episodes and name == "results":
            v = [_fields_to_map(r) for r in v]
        elif t is Phase and name == "rewards":
            v = {str(k): float(x) for k, x in v.items()}
        out[name] = v
    return out


def encode(msg: Any, run: str) -> bytes:
    """Serialize one message of the run ``run`` (any dataclass of this module) to msgpack bytes."""
    kind = KIND_OF.get(type(msg))
    if kind is None:
        raise TypeError(f"{type(msg).__name__} is not a wire message; known: {', '.join(TYPE_OF)}")
    body = {"v": SCHEMA_VERSION, "kind": kind, "run": run}
    body.update(_fields_to_map(msg))
    return msgpack.packb(body, use_bin_type=True)


# ---- decoding ---------------------------------------------------------------------------------


def decode(
    payload: bytes | bytearray | memoryview | Any,
    expected: type | tuple[type, ...],
    run: str,
    *,
    obs_size: int | None = None,
    max_bytes: int = MAX_MESSAGE_BYTES,
) -> Any:
    """Validate and decode one message of a kind in ``expected`` from the run ``run``.

    ``payload`` may also be a ``zenoh.ZBytes`` (``sample.payload``), checked for size before copying.
    ``obs_size``: when given, observations (chunk, batch) must have exactly this many values.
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
        m = msgpack.unpackb(
            payload, raw=False, use_list=True, strict_map_key=True,
            max_str_len=1 << 20, max_bin_len=max(max_bytes, 1), max_array_len=1 << 16, max_map_len=1 << 12,
            max_ext_len=0,
        )
    except Exception as e:  # msgpack raises many types (ExtraData, FormatError, ValueError, ...)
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
    _keys(m, _TOP_KEYS[t], kind)
    try:
        return _DECODERS[t](m, obs_size)
    except WireError:
        raise
    except Exception as e:  # defensive: a validator bug must still not crash a receiver
        raise WireError("field", f"{kind}: {type(e).__name__}: {str(e)[:200]}") from None
