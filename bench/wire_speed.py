"""Micro-benchmark of the training wire: encode and decode+validate of a chunk and of a sample reply.

    python bench/wire_speed.py [--against REV] [--reps 3000] [--obs-size 362]

A default chunk (64 transitions, 66 observation rows of D float32) and a default sample reply
(`learner.batches_per_request` batches of 64). With ``--against REV`` the common/wire.py of that git
revision is loaded beside this one and both run interleaved in one process (the only fair
comparison on a shared, noisy machine); medians in microseconds.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from common import wire
from common.config import Config

RUN = "20260101-000000-abcdef"
REPO = Path(__file__).resolve().parents[1]


def load_wire_of(rev: str, directory: Path):
    """common/wire.py as it was at git revision `rev`, imported under another module name."""
    path = directory / "wire_at_rev.py"
    path.write_text(subprocess.run(["git", "show", f"{rev}:common/wire.py"], cwd=REPO, check=True,
                                   capture_output=True, text=True).stdout)
    spec = importlib.util.spec_from_file_location("wire_at_rev", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["wire_at_rev"] = module
    spec.loader.exec_module(module)
    return module


def _arrays(names, n: int, d: int, rng) -> dict:
    """Plausible arrays for each named batch field (whatever fields that revision's Batch has)."""
    make = {
        "obs": lambda: rng.random((n, d), dtype=np.float32),
        "next_obs": lambda: rng.random((n, d), dtype=np.float32),
        "action": lambda: rng.integers(0, 7, n).astype(np.int64),
        "reward": lambda: rng.normal(size=n).astype(np.float32),
        "discount": lambda: np.full(n, 0.98, np.float32),
        "indices": lambda: np.arange(n, dtype=np.int64),  # in revisions with prioritized replay
        "is_weight": lambda: np.ones(n, np.float32),
    }
    return {name: make[name]() for name in names}


def messages(w, d: int, batches: int, rng) -> tuple:
    k = 64
    chunk_fields = {f.name for f in dataclasses.fields(w.Chunk)}
    incarnation = {"incarnation": "1a2b3c4d"} if "incarnation" in chunk_fields else {}  # older revisions lack it
    chunk = w.Chunk("actor-0", 7, 3, rng.random((k + 2, d), dtype=np.float32), np.arange(k, dtype=np.int32),
                    np.arange(2, k + 2, dtype=np.int32), rng.integers(0, 7, k).astype(np.int64),
                    rng.normal(size=k).astype(np.float32), np.full(k, 0.99**2, np.float32), **incarnation)
    names = [f.name for f in dataclasses.fields(w.Batch)]
    reply = w.Batches(1, "ok", [w.Batch(**_arrays(names, 64, d, rng)) for _ in range(batches)])
    return chunk, reply


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--against", metavar="REV", help="git revision whose common/wire.py to compare with")
    parser.add_argument("--reps", type=int, default=3000)
    parser.add_argument("--obs-size", type=int, default=362)
    args = parser.parse_args(argv)
    d, rng = args.obs_size, np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        variants = {"this": wire}
        if args.against:
            variants = {args.against: load_wire_of(args.against, Path(tmp)), "this": wire}
        cases = {name: (w, *messages(w, d, Config().learner.batches_per_request, rng)) for name, w in variants.items()}
        times = {(name, what, step): [] for name in cases for what in ("chunk", "reply") for step in ("enc", "dec")}
        for i in range(args.reps):
            for name in (list(cases) if i % 2 else list(cases)[::-1]):
                w, chunk, reply = cases[name]
                for what, msg, kind in (("chunk", chunk, w.Chunk), ("reply", reply, w.Batches)):
                    t0 = time.perf_counter()
                    payload = w.encode(msg, RUN)
                    t1 = time.perf_counter()
                    w.decode(payload, kind, RUN, obs_size=d)
                    times[(name, what, "enc")].append(t1 - t0)
                    times[(name, what, "dec")].append(time.perf_counter() - t1)
    for what in ("chunk", "reply"):
        for name in cases:
            enc, dec = times[(name, what, "enc")], times[(name, what, "dec")]
            both = statistics.median(a + b for a, b in zip(enc, dec, strict=True)) * 1e6
            print(f"{what:5s} {name:>10s}: encode {statistics.median(enc) * 1e6:7.1f} us, decode+validate "
                  f"{statistics.median(dec) * 1e6:7.1f} us, both {both:7.1f} us", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
