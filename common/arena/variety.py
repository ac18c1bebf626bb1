"""Per-episode variety (issue 19): the arena settings each new episode draws from its env's generator.

Training on one value of every setting makes a model that knows that value only; training on a range of
them makes it robust to the ones it meets later (a narrower camera, a noisier laser, more and faster
people, denser obstacles, a larger room). The ranges are the `arena.variety_*` settings (common/config.py;
empty = off). Two kinds of setting vary, and each goes where its kind already lives:

- the world's (room size and shape, static obstacle and human counts, human speeds and behaviours):
  `episode_arena` draws an arena config for the episode, and `scenario.generate_scenario` builds the
  episode's world from it, so what was drawn is in the Scenario (its `size`, `world` and walls, its
  obstacles and movers with their speeds and behaviours) and replays from its JSON;
- the sensors' (laser noise level, the camera's field of view, range, noise and dropout): `draw_sensors`
  draws a `Sensors` per episode, which `VectorArena` keeps in per-env arrays for its compiled observation
  kernel.

Draws happen in a fixed order (the world's at the start of `generate_scenario`, the sensors' after it, in
`VectorArena`'s episode start), each only for a setting that varies: with every range empty nothing is
drawn and every episode is the one without variety, bit for bit. The world's draws: room size, static
obstacles, humans, speed scale, world, unusual behaviour; the sensors': noise level, field of view, range,
detection noise, dropout.

`largest` is the widest value a setting takes in any episode, for what is sized or bounded once per env
(buffers, the observation bounds the wire checks chunks against).

Variety is what training draws from; a model is judged on its stage as the stage is defined. So every
greedy evaluation (the learner's gate, safety screens and learning curve, `learner.greedy_eval`,
`learner.robustness`) plays `without_variety` of the model's config; `--set arena.variety_X=...` on top
of that plays a varied one.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numpy as np

from common.config import ArenaConfig

WORLD_VARIETY = ("variety_size", "variety_num_static_obstacles", "variety_num_humans", "variety_human_speed_scale",
                 "variety_world", "variety_unusual_behaviour")
SENSOR_VARIETY = ("variety_noise", "variety_detection_fov_deg", "variety_detection_range", "variety_detection_noise",
                  "variety_detection_dropout")


class Sensors(NamedTuple):
    """One episode's sensors: the laser `noise` level, the camera's `fov_deg`, `range_m`, `noise_std` [m]
    and `dropout` (probability per frame of missing a seen mover)."""

    noise: str
    fov_deg: float
    range_m: float
    noise_std: float
    dropout: float


def varies_world(arena: ArenaConfig) -> bool:
    """Whether any world setting varies per episode."""
    return any(getattr(arena, name) for name in WORLD_VARIETY)


def varies_sensors(arena: ArenaConfig) -> bool:
    """Whether any sensor setting varies per episode."""
    return any(getattr(arena, name) for name in SENSOR_VARIETY)


def without_variety(arena: ArenaConfig) -> ArenaConfig:
    """`arena` with every variety range emptied: each episode is the stage's base setting."""
    return dataclasses.replace(arena, **{name: [] for name in WORLD_VARIETY + SENSOR_VARIETY})


def base_sensors(arena: ArenaConfig) -> Sensors:
    """The sensors of every episode without variety (the base settings; no dropout)."""
    return Sensors(arena.noise, arena.detection_fov_deg, arena.detection_range, arena.detection_noise, 0.0)


def _uniform(rng: np.random.Generator, bounds: list[float], base: float) -> float:
    """`base` when `bounds` is empty, else a uniform draw in [lo, hi] (lo + (hi - lo) * one double)."""
    if not bounds:
        return base
    return float(bounds[0] + (bounds[1] - bounds[0]) * rng.random())


def _integer(rng: np.random.Generator, bounds: list[int], base: int) -> int:
    """`base` when `bounds` is empty, else a uniform integer in lo..hi inclusive."""
    return base if not bounds else int(rng.integers(bounds[0], bounds[1] + 1))


def episode_arena(arena: ArenaConfig, rng: np.random.Generator) -> ArenaConfig:
    """The arena settings of the next episode's world: `arena` with the varying world settings drawn (in
    WORLD_VARIETY's order, each only where it varies); `arena` itself when none does. The room, obstacles and
    humans drawn are the stage's (crowd: crowd_size, crowd_num_static_obstacles, crowd_num_humans); the
    returned settings have no world ranges left."""
    if not varies_world(arena):
        return arena
    crowd = arena.stage == "crowd"
    size_key, obstacles_key, humans_key = (("crowd_size", "crowd_num_static_obstacles", "crowd_num_humans") if crowd
                                           else ("size", "num_static_obstacles", "num_humans"))
    changes = {
        size_key: _uniform(rng, arena.variety_size, getattr(arena, size_key)),
        obstacles_key: _integer(rng, arena.variety_num_static_obstacles, getattr(arena, obstacles_key)),
        humans_key: _integer(rng, arena.variety_num_humans, getattr(arena, humans_key)),
    }
    scale = _uniform(rng, arena.variety_human_speed_scale, 1.0)
    if arena.variety_world:
        changes["world"] = arena.variety_world[int(rng.integers(len(arena.variety_world)))]
    if arena.variety_human_speed_scale:
        changes.update(human_speed=arena.human_speed * scale, human_speed_min=arena.human_speed_min * scale,
                       human_speed_max=arena.human_speed_max * scale)
    if arena.variety_unusual_behaviour:
        changes["human_behaviours"] = behaviour_shares(arena.human_behaviours,
                                                       _uniform(rng, arena.variety_unusual_behaviour, 0.0))
    # the drawn values are this episode's settings: its own ranges are empty (stage_movers etc. read its counts)
    return dataclasses.replace(arena, **changes, **{name: [] for name in WORLD_VARIETY})


def behaviour_shares(shares: list[float], unusual: float) -> list[float]:
    """BEHAVIOURS shares with `unusual` of them not "regular" (the first): the others keep their proportions
    in `shares`, or share equally where those are all 0."""
    others = shares[1:]
    total = sum(others)
    weights = [s / total for s in others] if total > 0 else [1.0 / len(others)] * len(others)
    return [1.0 - unusual, *(unusual * w for w in weights)]


def draw_sensors(arena: ArenaConfig, rng: np.random.Generator) -> Sensors:
    """The next episode's sensors: the varying ones drawn (in SENSOR_VARIETY's order, each only where it
    varies), the rest the base settings'."""
    base = base_sensors(arena)
    if not varies_sensors(arena):
        return base
    levels = arena.variety_noise
    noise = levels[int(rng.integers(len(levels)))] if levels else base.noise
    return Sensors(
        noise=noise,
        fov_deg=_uniform(rng, arena.variety_detection_fov_deg, base.fov_deg),
        range_m=_uniform(rng, arena.variety_detection_range, base.range_m),
        noise_std=_uniform(rng, arena.variety_detection_noise, base.noise_std),
        dropout=_uniform(rng, arena.variety_detection_dropout, base.dropout),
    )


def half_fov(fov_deg: float) -> float:
    """[rad] `detection.in_view`'s bound on a seen mover's bearing; inf for a camera that sees all around."""
    return math.radians(fov_deg) / 2 if fov_deg < 360.0 else math.inf


def largest(arena: ArenaConfig, name: str) -> float:
    """The largest value setting `name` takes in any episode: the base's or its variety range's upper end.
    "stage_size" is the stage's room side (`ArenaConfig.stage_size`); "detection_dropout" has base 0."""
    if name == "stage_size":
        base, bounds = arena.stage_size(), arena.variety_size
    elif name == "detection_dropout":
        base, bounds = 0.0, arena.variety_detection_dropout
    else:
        base, bounds = getattr(arena, name), getattr(arena, f"variety_{name}")
    return most(base, bounds)


def most(base: float, bounds: list) -> float:
    """The larger of a base setting and its variety range's upper end (the base when the range is empty)."""
    return max([base, *bounds])
