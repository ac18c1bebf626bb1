"""Bad payloads for the fuzz test, each one checked to be refused by the receiver's own decoder.

`wire_variants(valid, run, rng, n)`: from one valid wire message, n mutants cycling through random
bytes, truncation, msgpack of the wrong shape (not a map, missing/extra keys, wrong types), wrong
dtypes and shapes, NaN/inf, oversize arrays and strings, another run's id, an older/newer schema
version and a wrong kind. `cdr_variants(valid, decode, rng, n, limit)`: the same idea for ROS CDR.
Mutants the decoder happens to accept are left out, so every payload fed is a bad one.
"""

from __future__ import annotations

import copy
from collections.abc import Callable

import msgpack
import numpy as np

from common import wire
from deploy.ros import messages as ros


def _arrays(m: dict) -> list[tuple[dict, str]]:
    """(parent, key) of every packed array in a decoded message map (nested lists and maps too)."""
    out = []

    def walk(node):
        if isinstance(node, dict):
            for k, v in node.items():
                if isinstance(v, dict) and set(v) == {"dtype", "shape", "data"}:
                    out.append((node, k))
                else:
                    walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    walk(m)
    return out


def _scalars(m: dict) -> list[tuple[dict, str]]:
    out = []

    def walk(node):
        if isinstance(node, dict):
            for k, v in node.items():
                if isinstance(v, (int, float, str, bool)) and k not in ("v", "kind", "run"):
                    out.append((node, k))
                elif not (isinstance(v, dict) and set(v) == {"dtype", "shape", "data"}):
                    walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    walk(m)
    return out


def _mutate(m: dict, which: int, rng: np.random.Generator) -> bytes | dict:
    arrays, scalars = _arrays(m), _scalars(m)
    pick = lambda seq: seq[int(rng.integers(len(seq)))]  # noqa: E731
    if which == 0:
        return rng.bytes(int(rng.integers(0, 400)))
    if which == 1:
        raw = msgpack.packb(m, use_bin_type=True)
        return raw[: int(rng.integers(0, len(raw)))]
    if which == 2:
        return msgpack.packb(pick([[1, 2, 3], 42, "chunk", None, 1.5, [m]]), use_bin_type=True)
    if which == 3:
        m["v"] = pick([0, 2, "1", None])  # an older (or unknown) schema version
    elif which == 4:
        m["run"] = pick(["another-run", "", 7])
    elif which == 5:
        m["kind"] = pick(["chunk", "weights", "episodes", "control", "nope", 3])
        if m["kind"] == m.get("kind_was"):
            m["kind"] = "nope"
    elif which == 6:
        body = [k for k in m if k not in ("v", "kind", "run")]
        if body:
            del m[pick(body)]
        else:
            m["extra"] = 1
    elif which == 7:
        m["unexpected"] = [1, 2]
    elif which == 8 and arrays:
        parent, key = pick(arrays)
        a = parent[key]
        a["dtype"] = pick(["float64", "int8", "float16", "object", 5])
    elif which == 9 and arrays:
        parent, key = pick(arrays)
        a = parent[key]
        a["shape"] = [*a["shape"], 2] if rng.random() < 0.5 else [x + 1 for x in a["shape"]] or [1]
    elif which == 10 and arrays:
        float_arrays = [(p, k) for p, k in arrays if p[k]["dtype"] in ("float32", "float64")]
        if float_arrays:
            parent, key = pick(float_arrays)
            a = parent[key]
            values = np.frombuffer(a["data"], dtype=a["dtype"]).copy()
            if values.size:
                values[int(rng.integers(values.size))] = pick([np.nan, np.inf, -np.inf])
                a["data"] = values.tobytes()
            else:
                a["data"] = b"\x00"
        else:
            m["v"] = 0
    elif which == 11 and arrays:  # oversize: far more rows than any limit allows
        parent, key = pick(arrays)
        parent[key] = {"dtype": "uint8", "shape": [5_000_000], "data": bytes(5_000_000)}
    elif which == 12 and scalars:
        parent, key = pick(scalars)
        parent[key] = pick([float("nan"), float("inf"), "x" * 100_000, -1, 2**63 - 1, [1], None, True])
    else:
        m["v"] = 0
    return m


def wire_variants(valid: bytes, expected: type, run: str, rng: np.random.Generator, n: int,
                  obs_size: int | None = None) -> list[bytes]:
    """n payloads derived from `valid`, every one refused by `wire.decode(..., expected, run)`."""
    base = msgpack.unpackb(valid, raw=False)
    out: list[bytes] = []
    attempt = 0
    while len(out) < n:
        attempt += 1
        mutated = _mutate(copy.deepcopy(base), attempt % 13, rng)
        payload = mutated if isinstance(mutated, bytes) else msgpack.packb(mutated, use_bin_type=True)
        try:
            wire.decode(payload, expected, run, obs_size=obs_size)
        except wire.WireError:
            out.append(payload)
    return out


def cdr_variants(valid: bytes, decode: Callable[[bytes], object], rng: np.random.Generator, n: int, limit: int,
                 nan_payloads: list[bytes]) -> list[bytes]:
    """n CDR payloads around `valid` (random, truncated, bad header, oversize, NaN), all refused by `decode`."""
    out: list[bytes] = []
    attempt = 0
    while len(out) < n:
        attempt += 1
        which = attempt % 6
        if which == 0:
            payload = rng.bytes(int(rng.integers(0, 300)))
        elif which == 1:
            payload = valid[: int(rng.integers(0, len(valid)))]
        elif which == 2:
            payload = bytes([int(rng.integers(2, 256))]) + valid[1:]  # not a CDR encapsulation header
        elif which == 3:
            payload = valid + bytes(limit)  # oversize
        elif which == 4:
            payload = nan_payloads[attempt % len(nan_payloads)]
        else:
            raw = bytearray(valid)
            for _ in range(4):
                raw[int(rng.integers(4, len(raw)))] = int(rng.integers(256))
            payload = bytes(raw)
        try:
            decode(payload)
        except ros.RosDecodeError:  # the one error the receivers catch: anything else is a bug to see
            out.append(payload)
    return out
