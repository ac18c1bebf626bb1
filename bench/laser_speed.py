"""Laser ray-caster speed: scans per second on one core, for one environment per call and for a batch.

Scenes (4 m x 4 m arena, the sensor at random free-ish poses):
  (a) `random`: 40 random segments + 8 circles (the issue's reference trial).
  (b) `static`: 4 walls + 8 convex polygons of 3-6 edges (the static stage's laser geometry).
  (c) `semantic`: (b) + 4 moving circles + 5 more (3 humans, 2 robots).
Each is timed with N=1 environment per `cast_scans` call and with N=16 (one call for the batch), plus a
profile line: the same scenes through an unculled kernel (every beam against every shape), to show what
the angle culling buys. The last line printed is one JSON object with every figure.

Run: `python bench/laser_speed.py [--seconds 1.0]` (single-threaded; figures on a shared machine are noisy).
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np
from numba import njit

from common.arena.laser import beam_directions, cast_scans, warmup

ARENA = 4.0
NUM_BEAMS = 360
RANGE_MIN = 0.12
RANGE_MAX = 3.5


def _walls() -> np.ndarray:
    h = ARENA / 2
    corners = np.array([[-h, -h], [h, -h], [h, h], [-h, h]])
    return np.concatenate([corners, np.roll(corners, -1, axis=0)], axis=1)


def _polygon(rng: np.random.Generator) -> np.ndarray:
    sides = int(rng.integers(3, 7))
    centre = rng.uniform(-1.6, 1.6, 2)
    radius = rng.uniform(0.05, 0.4)
    angles = rng.uniform(0, 2 * np.pi) + np.arange(sides) * (2 * np.pi / sides)
    pts = centre + radius * np.column_stack([np.cos(angles), np.sin(angles)])
    return np.concatenate([pts, np.roll(pts, -1, axis=0)], axis=1)


def _circles(rng: np.random.Generator, count: int, radius: tuple[float, float]) -> np.ndarray:
    return np.column_stack([rng.uniform(-1.8, 1.8, (count, 2)), rng.uniform(*radius, count)])


def make_scene(kind: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(segments (S,4), circles (C,3)) of one scene of the given kind."""
    if kind == "random":
        centres = rng.uniform(-2.0, 2.0, (40, 2))
        angle = rng.uniform(0, 2 * np.pi, 40)
        half = rng.uniform(0.05, 1.0, (40, 1)) * np.column_stack([np.cos(angle), np.sin(angle)])
        return np.concatenate([centres - half, centres + half], axis=1), _circles(rng, 8, (0.05, 0.4))
    segments = np.concatenate([_walls()] + [_polygon(rng) for _ in range(8)])
    if kind == "static":
        return segments, np.zeros((0, 3))
    if kind == "semantic":
        return segments, np.concatenate([_circles(rng, 4, (0.15, 0.15)), _circles(rng, 5, (0.11, 0.2))])
    raise ValueError(f"unknown scene {kind!r}")


def make_batch(kind: str, n: int, rng: np.random.Generator):
    scenes = [make_scene(kind, rng) for _ in range(n)]
    max_s = max(s.shape[0] for s, _ in scenes)
    max_c = max(c.shape[0] for _, c in scenes)
    segments = np.zeros((n, max_s, 4))
    circles = np.zeros((n, max_c, 3))
    for e, (s, c) in enumerate(scenes):
        segments[e, : len(s)] = s
        circles[e, : len(c)] = c
    seg_counts = np.array([len(s) for s, _ in scenes], dtype=np.int64)
    circ_counts = np.array([len(c) for _, c in scenes], dtype=np.int64)
    poses = np.column_stack([rng.uniform(-1.7, 1.7, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    return poses, segments, seg_counts, circles, circ_counts


@njit(cache=True, fastmath=False)
def _unculled_kernel(poses, segments, seg_counts, circles, circ_counts, cos_b, sin_b, range_min, range_max, out):
    """Profile baseline only: every beam against every shape (same math as the culled kernel, no cones)."""
    num_beams = cos_b.shape[0]
    for e in range(poses.shape[0]):
        ct = math.cos(poses[e, 2])
        st = math.sin(poses[e, 2])
        for i in range(num_beams):
            ux = ct * cos_b[i] - st * sin_b[i]
            uy = st * cos_b[i] + ct * sin_b[i]
            best = range_max
            for k in range(seg_counts[e]):
                x1 = segments[e, k, 0] - poses[e, 0]
                y1 = segments[e, k, 1] - poses[e, 1]
                ex = segments[e, k, 2] - segments[e, k, 0]
                ey = segments[e, k, 3] - segments[e, k, 1]
                denom = ux * ey - uy * ex
                if denom != 0.0:
                    t = (x1 * ey - y1 * ex) / denom
                    if t >= 0.0 and t < best:
                        s = (x1 * uy - y1 * ux) / denom
                        if 0.0 <= s <= 1.0:
                            best = t
            for k in range(circ_counts[e]):
                cx = circles[e, k, 0] - poses[e, 0]
                cy = circles[e, k, 1] - poses[e, 1]
                r = circles[e, k, 2]
                b = ux * cx + uy * cy
                disc = b * b - (cx * cx + cy * cy - r * r)
                if b > 0.0 and disc >= 0.0:
                    t = b - math.sqrt(disc)
                    if t < best:
                        best = t
            out[e, i] = max(best, range_min)


def _rate(call, n_envs: int, seconds: float, repeats: int = 3) -> float:
    """Scans per second of `call` (which casts n_envs scans): the best of `repeats` windows of `seconds` / repeats,
    since on a shared machine the slow windows measure the neighbours, not the kernel."""
    call()
    best = 0.0
    for _ in range(repeats):
        calls = 0
        start = time.perf_counter()
        deadline = start + seconds / repeats
        while True:
            for _ in range(20):
                call()
            calls += 20
            now = time.perf_counter()
            if now >= deadline:
                break
        best = max(best, calls * n_envs / (now - start))
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=1.0, help="timing window per figure")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    t0 = time.perf_counter()
    warmup()
    figures: dict[str, float] = {"warmup_s": round(time.perf_counter() - t0, 3)}
    cos_b, sin_b = beam_directions(NUM_BEAMS)
    rng = np.random.default_rng(args.seed)
    for kind in ("random", "static", "semantic"):
        for n in (1, 16):
            # Several pre-built batches, cycled, so one lucky pose does not decide the figure.
            batches = [make_batch(kind, n, rng) for _ in range(8)]
            out = np.empty((n, NUM_BEAMS), dtype=np.float32)
            cycle = {"i": 0}

            def culled(batches=batches, out=out, cycle=cycle):
                b = batches[cycle["i"] % len(batches)]
                cycle["i"] += 1
                cast_scans(*b, NUM_BEAMS, RANGE_MIN, RANGE_MAX, out=out)

            def unculled(batches=batches, out=out, cycle=cycle):
                b = batches[cycle["i"] % len(batches)]
                cycle["i"] += 1
                _unculled_kernel(*b, cos_b, sin_b, RANGE_MIN, RANGE_MAX, out)

            rate = _rate(culled, n, args.seconds)
            figures[f"{kind}_n{n}"] = round(rate)
            line = f"{kind:9s} N={n:2d}: {rate:10.0f} scans/s (culled)"
            if n == 16:
                base = _rate(unculled, n, args.seconds / 2)
                figures[f"{kind}_n{n}_unculled"] = round(base)
                line += f"   {base:9.0f} scans/s unculled kernel (x{rate / base:.1f} from culling)"
            print(line, flush=True)
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
