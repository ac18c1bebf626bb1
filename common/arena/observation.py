"""The observation layout: the one module that knows where each input of the network lives.

The laser convention (the ROS LaserScan one) is stated here once for the whole project:
beam `i` points at angle `i * 2*pi / num_beams` from the robot's heading, counter-clockwise, so
beam 0 looks straight ahead, beam 90 to the robot's left, beam 180 behind, beam 270 to its right.
Ranges are measured from the laser, which sits `arena.laser_offset_x` ahead of the robot's centre
(the Burger's base_scan, 0.032 m behind it); the goal and the detections from the centre.

| index                 | input                                   | unit | range                 |
|-----------------------|-----------------------------------------|------|-----------------------|
| 0 .. B-1              | laser ranges, beam i at i degrees (CCW) | m    | [range_min, range_max]|
| B                     | goal distance (robot centre to goal)    | m    | [0, arena diagonal]   |
| B+1                   | goal angle, relative to the heading     | rad  | (-pi, pi], CCW > 0    |
| B+2 (semantic only)   | clearance to the nearest human          | m    | NO_DETECTION_DISTANCE if none |
| B+3 (semantic only)   | angle to the nearest human              | rad  | (-pi, pi], 0 if none  |
| B+4 (semantic only)   | clearance to the nearest other robot    | m    | NO_DETECTION_DISTANCE if none |
| B+5 (semantic only)   | angle to the nearest other robot        | rad  | (-pi, pi], 0 if none  |
| M .. (Kh > 1)         | humans 2..Kh, nearest first: clearance, angle | m, rad | as B+2, B+3 |
| .. (Kr > 1)           | robots 2..Kr, nearest first: clearance, angle | m, rad | as B+4, B+5 |
| V .. (velocities)     | humans 1..Kh, then robots 1..Kr: vx, vy, tracked | m/s, 1 | +-gate speed; 0, 1 |
| S .. S+H*B-1 (H > 0)  | past scan k = 1..H (1: the last), beam i: range(t-k) - range(t) | m | +-(max - min) |

M = B+6, V = B+2+2(Kh+Kr), S = the end of everything before. Kh = `arena.observed_humans`, Kr =
`arena.observed_robots`, H = `arena.scan_history` (config.py says what each is for). Only the first six
rows are the paper's (Kh = Kr = 1, no velocities, no history: `beams360+goal+semantic`); every other input
is appended after them, so a paper model can start any layout (`common.network.widen_inputs`), and
`ObservationLayout.name` spells out every setting (`beams360+goal+semantic+humans3+velocities+history2`).

Motion inputs, and what an episode's first observation holds:

- Velocities: `common.arena.detection.track_velocities` (one function, run by the simulator on its
  camera's reports and by the deployed packer on its PoseArrays), from the detections of consecutive
  frames: vx, vy is the mover's own velocity (the robot's motion taken out) in the current robot frame;
  tracked is 1 when the detection was matched to one of the previous frame's, else 0 with vx = vy = 0 (a
  mover just seen, and every mover of an episode's first observation). Slots without a mover hold
  NO_DETECTION_DISTANCE, NO_DETECTION_ANGLE, 0, 0, 0.
- Scan history: differences, not stacked scans. The information is the same (the current scan plus the
  differences give the past scans back), but a difference is 0 wherever nothing moved and the robot did
  not turn, and non-zero exactly where something did: the network need not learn to subtract two 360-beam
  vectors before it can see motion. An episode's first observation has no past: its differences are 0
  (the past scans read as the current one). A step of this memory is a sensor frame: one
  `VectorArena.step` in training, a new scan (history) or detection message (velocities) in deployment.

Clearance is centre distance minus both radii. Everything else (actors, replay, learner, the
deployed agent) asks this module for sizes, slices and names, and never counts indices itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.arena.variety import largest
from common.config import ArenaConfig, Config
from common.geometry import NO_DETECTION_ANGLE, NO_DETECTION_DISTANCE

DETECTION_NOISE_SIGMAS = 10.0  # the largest detection noise draw, in standard deviations, `observation_bounds` allows
MOVER_CLASSES = ("human", "robot")  # the semantic inputs' two classes, in the table's order
# the columns of a table of detections, nearest first (`detection.nearest_detections`, `pack`)
DETECTION_COLUMNS = ("clearance", "angle", "vx", "vy", "tracked")
NO_DETECTION_ROW = (NO_DETECTION_DISTANCE, NO_DETECTION_ANGLE, 0.0, 0.0, 0.0)  # a slot without a mover


@dataclass(frozen=True)
class ObservationLayout:
    """Where each input lives (the module's table). `humans`, `robots` and `velocities` need `semantic`."""

    num_beams: int = 360
    semantic: bool = False
    humans: int = 1  # Kh, nearest seen humans given
    robots: int = 1  # Kr, nearest seen robots given
    velocities: bool = False
    history: int = 0  # H, past scans given as differences

    def __post_init__(self):
        if self.num_beams < 1 or self.humans < 1 or self.robots < 1 or self.history < 0:
            raise ValueError(f"layout needs num_beams, humans, robots >= 1 and history >= 0, got {self}")
        if not self.semantic and (self.humans != 1 or self.robots != 1 or self.velocities):
            raise ValueError(f"humans, robots and velocities need a semantic layout, got {self}")

    @property
    def size(self) -> int:
        return self.history_slice.stop

    @property
    def name(self) -> str:
        """A stable identifier stored with every model, e.g. `beams360+goal+semantic`: every setting that is
        not the paper's is appended (`+humans3`, `+robots2`, `+velocities`, `+history4`)."""
        parts = [f"beams{self.num_beams}", "goal"]
        if self.semantic:
            parts.append("semantic")
        if self.humans != 1:
            parts.append(f"humans{self.humans}")
        if self.robots != 1:
            parts.append(f"robots{self.robots}")
        if self.velocities:
            parts.append("velocities")
        if self.history:
            parts.append(f"history{self.history}")
        return "+".join(parts)

    @property
    def ranges(self) -> slice:
        return slice(0, self.num_beams)

    @property
    def goal(self) -> slice:
        return slice(self.num_beams, self.num_beams + 2)

    @property
    def human(self) -> slice:
        """The nearest human's (clearance, angle), the paper's input."""
        return self.mover("human", 0)

    @property
    def robot(self) -> slice:
        """The nearest other robot's (clearance, angle), the paper's input."""
        return self.mover("robot", 0)

    def count(self, cls: str) -> int:
        """How many movers of a class ("human" or "robot") the layout gives (0 without semantic inputs)."""
        if cls not in MOVER_CLASSES:
            raise ValueError(f"unknown mover class {cls!r}; allowed: {', '.join(MOVER_CLASSES)}")
        return 0 if not self.semantic else self.humans if cls == "human" else self.robots

    def mover(self, cls: str, j: int) -> slice:
        """(clearance, angle) of the j-th nearest (0: the nearest) seen mover of a class."""
        self._require(cls, j)
        b = self.num_beams + 2
        if j == 0:
            return slice(b + 2 * MOVER_CLASSES.index(cls), b + 2 * MOVER_CLASSES.index(cls) + 2)
        start = b + 4 + 2 * (j - 1) + (0 if cls == "human" else 2 * (self.humans - 1))
        return slice(start, start + 2)

    def velocity(self, cls: str, j: int) -> slice:
        """(vx, vy, tracked) of the j-th nearest seen mover of a class."""
        self._require(cls, j)
        if not self.velocities:
            raise ValueError(f"layout {self.name} has no velocity inputs")
        start = self._velocity_start + 3 * (j + (0 if cls == "human" else self.humans))
        return slice(start, start + 3)

    @property
    def history_slice(self) -> slice:
        """The H past scans' differences to the current one, scan k (1 the previous) at k-1 beams blocks."""
        return slice(self._history_start, self._history_start + self.history * self.num_beams)

    @property
    def _velocity_start(self) -> int:
        return self.num_beams + 2 + (2 * (self.humans + self.robots) if self.semantic else 0)

    @property
    def _history_start(self) -> int:
        return self._velocity_start + (3 * (self.humans + self.robots) if self.velocities else 0)

    def starts(self) -> tuple[np.ndarray, np.ndarray]:
        """(2, K) int64 each, K = max(Kh, Kr, 1), rows in MOVER_CLASSES order: the index of mover j's
        clearance and of its vx (-1 where the layout has none): the compiled packing's addresses."""
        k = max(self.humans, self.robots)
        pairs = np.full((2, k), -1, dtype=np.int64)
        velocities = np.full((2, k), -1, dtype=np.int64)
        for row, cls in enumerate(MOVER_CLASSES):
            for j in range(self.count(cls)):
                pairs[row, j] = self.mover(cls, j).start
                if self.velocities:
                    velocities[row, j] = self.velocity(cls, j).start
        return pairs, velocities

    def inputs(self) -> list[str]:
        """What each index holds, by name (`range[i]`, `goal.distance`, `human[j].vx`, `history[k][i]`, ...)."""
        names = [f"range[{i}]" for i in range(self.num_beams)] + ["goal.distance", "goal.angle"]
        names += [""] * (self.size - len(names))
        for cls in MOVER_CLASSES:
            for j in range(self.count(cls)):
                names[self.mover(cls, j)] = (f"{cls}[{j}].clearance", f"{cls}[{j}].angle")
                if self.velocities:
                    names[self.velocity(cls, j)] = (f"{cls}[{j}].vx", f"{cls}[{j}].vy", f"{cls}[{j}].tracked")
        start = self.history_slice.start
        names[start:] = [f"history[{k + 1}][{i}]" for k in range(self.history) for i in range(self.num_beams)]
        return names

    def extends(self, other: ObservationLayout) -> bool:
        """Whether `other`'s inputs are this layout's first ones, each where `other` has it: then a network
        of `other` starts one of this layout with zero weights on the rest (`common.network.widen_inputs`)."""
        return other.size <= self.size and self.inputs()[: other.size] == other.inputs()

    def _require(self, cls: str, j: int) -> None:
        if not self.semantic:
            raise ValueError(f"layout {self.name} has no semantic inputs")
        if not 0 <= j < self.count(cls):
            raise ValueError(f"layout {self.name} gives {self.count(cls)} {cls}s, not a number {j + 1}")

    def pack(
        self,
        ranges: np.ndarray,
        goal_distance: np.ndarray | float,
        goal_angle: np.ndarray | float,
        human: np.ndarray | tuple | None = None,
        robot: np.ndarray | tuple | None = None,
        past_ranges: np.ndarray | None = None,
    ) -> np.ndarray:
        """Build observations: `ranges` is (B,) or (N, B); the rest broadcast to the batch.

        `human` and `robot`: what was seen of the class, None (nothing), one (clearance, angle) pair (the
        nearest, no velocity), a pair of (N,) arrays (the nearest of each row), or a (K, 5) table of
        DETECTION_COLUMNS rows, nearest first (`detection.nearest_detections`); slots beyond what is given
        read NO_DETECTION_ROW. They are ignored by a non-semantic layout.
        `past_ranges`: (H, B) or (N, H, B), the previous observations' ranges, the last first; None: no past
        (an episode's first observation, differences 0).
        """
        ranges = np.asarray(ranges, dtype=np.float32)
        single = ranges.ndim == 1
        ranges2 = ranges[None] if single else ranges
        if ranges2.shape[-1] != self.num_beams:
            raise ValueError(f"expected {self.num_beams} ranges, got {ranges2.shape[-1]}")
        n = ranges2.shape[0]
        obs = np.empty((n, self.size), dtype=np.float32)
        obs[:, self.ranges] = ranges2
        obs[:, self.num_beams] = goal_distance
        obs[:, self.num_beams + 1] = goal_angle
        for cls, seen in (("human", human), ("robot", robot)):
            table = _detection_table(seen, n)
            for j in range(self.count(cls)):
                row = table[:, j] if j < table.shape[1] else np.array(NO_DETECTION_ROW)[None]
                obs[:, self.mover(cls, j)] = row[:, :2]
                if self.velocities:
                    obs[:, self.velocity(cls, j)] = row[:, 2:]
        if self.history:
            past = np.repeat(ranges2[:, None], self.history, axis=1) if past_ranges is None else np.broadcast_to(
                np.asarray(past_ranges, dtype=np.float32), (n, self.history, self.num_beams))
            obs[:, self.history_slice] = (past - ranges2[:, None]).reshape(n, -1)
        return obs[0] if single else obs

    def to_dict(self) -> dict:
        return {"name": self.name, "num_beams": self.num_beams, "semantic": self.semantic, "humans": self.humans,
                "robots": self.robots, "velocities": self.velocities, "history": self.history, "size": self.size}

    @classmethod
    def from_dict(cls, data: dict) -> ObservationLayout:
        """The layout of `to_dict`; a model saved before the motion inputs (no such keys) has the paper's."""
        layout = cls(num_beams=int(data["num_beams"]), semantic=bool(data["semantic"]),
                     humans=int(data.get("humans", 1)), robots=int(data.get("robots", 1)),
                     velocities=bool(data.get("velocities", False)), history=int(data.get("history", 0)))
        if ("size" in data and int(data["size"]) != layout.size) or data.get("name", layout.name) != layout.name:
            raise ValueError(f"inconsistent layout {data}")
        return layout


def _detection_table(seen, n: int) -> np.ndarray:
    """`pack`'s `human`/`robot` argument as an (N, K, 5) table of DETECTION_COLUMNS rows."""
    if seen is None:
        return np.empty((n, 0, 5))
    table = None if isinstance(seen, tuple) else np.asarray(seen, dtype=np.float64)
    if table is None or table.shape == (2,):  # (clearance, angle): the nearest, scalars or (N,) arrays
        if len(seen) != 2:
            raise ValueError(f"expected a (clearance, angle) pair or a (K, 5) table, got {len(seen)} values")
        pair = np.zeros((n, 1, 5))
        pair[:, 0, 0], pair[:, 0, 1] = seen
        return pair
    if table.ndim != 2 or table.shape[1] != len(DETECTION_COLUMNS):
        raise ValueError(f"expected a (clearance, angle) pair or a (K, 5) table, got shape {table.shape}")
    return np.broadcast_to(table, (n, *table.shape))


def layout_for(stage: str, num_beams: int = 360, semantic_observation: bool | None = None) -> ObservationLayout:
    """The paper's layout a stage trains with: semantic inputs on the stages with people (`semantic`, `crowd`),
    unless forced either way. `arena_layout` adds an arena config's motion inputs."""
    semantic = (stage in ("semantic", "crowd")) if semantic_observation is None else bool(semantic_observation)
    return ObservationLayout(num_beams=num_beams, semantic=semantic)


def arena_layout(arena: ArenaConfig, stage: str | None = None) -> ObservationLayout:
    """The layout an arena config trains with on `stage` (default its own): `layout_for`'s, with the
    configured motion inputs (the counts and velocities only where the layout is semantic)."""
    base = layout_for(arena.stage if stage is None else stage, arena.num_beams, arena.semantic_observation)
    semantic = base.semantic
    return ObservationLayout(
        num_beams=base.num_beams, semantic=semantic, humans=arena.observed_humans if semantic else 1,
        robots=arena.observed_robots if semantic else 1, velocities=arena.observed_velocities and semantic,
        history=arena.scan_history,
    )


def observation_bounds(config: Config, layout: ObservationLayout) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) float32 of every observation value the simulation can produce (the tables in this
    module's and in `env.py`'s docstrings): the Gymnasium spaces, and the ranges a received chunk is
    checked against (`common.wire.Plausibility`).

    Robot and goal lie inside the square arena, so the goal distance is at most its diagonal. A seen
    human or robot lies within `detection_range` and the arena; its reported position carries Gaussian
    noise, bounded here at DETECTION_NOISE_SIGMAS standard deviations (a larger draw has a probability
    below 1e-20). A clearance is never below minus both radii (the centres coincide). A velocity is a
    matched displacement within the gate over the frame interval, so no component exceeds
    `velocity_gate_speed` (smoothing averages such values); a scan difference lies within the ranges' span.
    With per-episode variety (`common/arena/variety.py`) each bound is that of the largest room, camera
    range and detection noise any episode draws.
    """
    arena = config.arena
    diagonal = math.sqrt(2.0) * largest(arena, "stage_size")
    low = np.empty(layout.size, dtype=np.float32)
    high = np.empty(layout.size, dtype=np.float32)
    low[layout.ranges], high[layout.ranges] = arena.range_min, arena.range_max
    low[layout.goal] = (0.0, -np.pi)
    high[layout.goal] = (diagonal, np.pi)
    deepest = arena.robot_radius + max(arena.human_radius, arena.other_robot_radius, arena.dynamic_obstacle_radius)
    noise = DETECTION_NOISE_SIGMAS * math.sqrt(2.0) * largest(arena, "detection_noise")
    farthest = min(largest(arena, "detection_range"), diagonal) + noise
    speed = arena.velocity_gate_speed * (1 + 1e-6)  # the gate's test and the division round
    for cls in MOVER_CLASSES:
        for j in range(layout.count(cls)):
            low[layout.mover(cls, j)] = (-deepest, -np.pi)
            high[layout.mover(cls, j)] = (max(NO_DETECTION_DISTANCE, farthest), np.pi)
            if layout.velocities:
                low[layout.velocity(cls, j)] = (-speed, -speed, 0.0)
                high[layout.velocity(cls, j)] = (speed, speed, 1.0)
    span = arena.range_max - arena.range_min
    low[layout.history_slice], high[layout.history_slice] = -span, span
    return low, high
