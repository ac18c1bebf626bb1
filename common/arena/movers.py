"""Motion models of the things that move: round obstacles, humans and other robots.

Each mover is a round body of the pymunk world (see `world.py`). Once per control step its model turns
the mover's actual position into a velocity command; the physics then moves it, sliding along walls,
obstacles and other movers. A mover's randomness comes from its own generator seeded by
`MoverSpec.seed`, and the models read only the mover's own state, so a scenario's mover motion is a
deterministic function of its seeds, the same for every planner (the robot is a sensor shape the movers
pass through, so it never pushes them; touching one is a collision for the robot).

- `obstacle`: a random walk at constant speed. Each step, with probability `turn_rate`, the heading
  turns by U(+-30 deg); when blocked (it moved less than half the commanded distance) it takes a new
  uniform heading.
- `human`: walks to random waypoints inside the arena. With probability `stop_rate` per step it stops
  where it is for `stop_duration` s; a waypoint reached (within 0.1 m) or being blocked gives a new one.
- `robot`: drives like a differential-drive robot at constant speed with a turn rate U(+-1 rad/s),
  redrawn with probability `turn_change_rate` per step; when blocked it turns around by pi + U(+-0.5).
"""

from __future__ import annotations

import math

import numpy as np

from common.arena.scenario import MoverSpec

WAYPOINT_REACHED = 0.1  # [m]
_BUFFER = 64  # uniform draws fetched per refill (fixed, so the stream is a function of the seed only)


class _Uniforms:
    """U[0, 1) draws from a mover's own generator, fetched in fixed blocks as Python floats (fast)."""

    __slots__ = ("_rng", "_values", "_next")

    def __init__(self, seed: int):
        self._rng = np.random.Generator(np.random.PCG64(seed))
        self._values: list[float] = []
        self._next = 0

    def __call__(self) -> float:
        if self._next >= len(self._values):
            self._values = self._rng.random(_BUFFER).tolist()
            self._next = 0
        value = self._values[self._next]
        self._next += 1
        return value

    def uniform(self, low: float, high: float) -> float:
        return low + (high - low) * self()


class MoverModel:
    """Base: turns the mover's position into a velocity command once per control step."""

    kind = ""

    def __init__(self, spec: MoverSpec, half_size: float):
        self.radius = spec.radius
        self.speed = spec.speed
        self.heading = spec.heading
        self.random = _Uniforms(spec.seed)
        self.half = half_size - spec.radius - 0.02  # where the centre may go
        self._last = (spec.position[0], spec.position[1])
        self._commanded = 0.0  # [m] distance commanded over the last step

    def command(self, x: float, y: float, dt: float) -> tuple[float, float]:
        """Velocity (vx, vy) [m/s] for the next control step, given the mover's position now."""
        moved = math.hypot(x - self._last[0], y - self._last[1])
        blocked = self._commanded > 0.0 and moved < 0.5 * self._commanded
        self._last = (x, y)
        vx, vy = self._plan(x, y, blocked, dt)
        self._commanded = math.hypot(vx, vy) * dt
        return vx, vy

    def _plan(self, x: float, y: float, blocked: bool, dt: float) -> tuple[float, float]:
        raise NotImplementedError


class RandomWalkObstacle(MoverModel):
    kind = "obstacle"

    def __init__(self, spec: MoverSpec, half_size: float, turn_rate: float):
        super().__init__(spec, half_size)
        self.turn_rate = turn_rate

    def _plan(self, x, y, blocked, dt):
        if blocked:
            self.heading = self.random.uniform(-math.pi, math.pi)
        elif self.random() < self.turn_rate:
            self.heading += self.random.uniform(-math.pi / 6, math.pi / 6)
        return self.speed * math.cos(self.heading), self.speed * math.sin(self.heading)


class Human(MoverModel):
    kind = "human"

    def __init__(self, spec: MoverSpec, half_size: float, stop_rate: float, stop_duration: float):
        super().__init__(spec, half_size)
        self.stop_rate = stop_rate
        self.stop_duration = stop_duration
        self.stopped_for = 0.0  # [s] left standing still
        self.waypoint = self._new_waypoint()

    def _new_waypoint(self) -> tuple[float, float]:
        return self.random.uniform(-self.half, self.half), self.random.uniform(-self.half, self.half)

    def _plan(self, x, y, blocked, dt):
        if self.stopped_for > 1e-9:  # (tolerance: repeated subtraction of dt)
            self.stopped_for -= dt
            return 0.0, 0.0
        if self.random() < self.stop_rate:
            self.stopped_for = self.stop_duration - dt  # this step is the first of the stop
            return 0.0, 0.0
        dx, dy = self.waypoint[0] - x, self.waypoint[1] - y
        distance = math.hypot(dx, dy)
        if blocked or distance < WAYPOINT_REACHED:
            self.waypoint = self._new_waypoint()
            dx, dy = self.waypoint[0] - x, self.waypoint[1] - y
            distance = math.hypot(dx, dy)
        if distance < 1e-9:
            return 0.0, 0.0
        self.heading = math.atan2(dy, dx)
        scale = self.speed / distance
        return dx * scale, dy * scale


class OtherRobot(MoverModel):
    kind = "robot"

    def __init__(self, spec: MoverSpec, half_size: float, turn_change_rate: float):
        super().__init__(spec, half_size)
        self.turn_change_rate = turn_change_rate
        self.turn_rate = 0.0  # [rad/s]

    def _plan(self, x, y, blocked, dt):
        if blocked:
            self.heading += math.pi + self.random.uniform(-0.5, 0.5)
        if self.random() < self.turn_change_rate:
            self.turn_rate = self.random.uniform(-1.0, 1.0)
        self.heading += self.turn_rate * dt
        return self.speed * math.cos(self.heading), self.speed * math.sin(self.heading)


def make_mover(spec: MoverSpec, config) -> MoverModel:
    """The motion model for a spec, with the ArenaConfig's (`config.arena`) behaviour parameters."""
    arena = config.arena
    half = arena.size / 2
    if spec.kind == "obstacle":
        return RandomWalkObstacle(spec, half, arena.dynamic_obstacle_turn_rate)
    if spec.kind == "human":
        return Human(spec, half, arena.human_stop_rate, arena.human_stop_duration_s)
    if spec.kind == "robot":
        return OtherRobot(spec, half, arena.other_robot_turn_change_rate)
    raise ValueError(f"unknown mover kind {spec.kind!r}; allowed: obstacle, human, robot")
