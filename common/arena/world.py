"""`ArenaWorld`: one arena — walls, static obstacles, movers, the robot, the goal — stepped by `physics.py`.

Frames and units as in `scenario.py` (metres, radians, origin at the arena's centre, CCW angles).

- Walls: four segments on the border of the `size` x `size` square, or the scenario's own `walls`
  (a corridor, a rooms plan, a map's: `worlds.py`).
- Static obstacles: convex polygons (their edges, as segments) and circles.
- Movers (round obstacles, humans, other robots): circles driven by their motion models (`movers.py`,
  `social_force.py`) once per control step; they slide along walls, obstacles and each other.
- The robot: a differential-drive disc of `robot_radius`, moved along the exact arc of its (v, w)
  command. Movers pass through it (it never pushes them). A move that would overlap anything is undone
  — the robot stops at its last free pose — and counts as a collision (`robot_in_collision()`), as does a
  mover walking into the standing robot; `contact()` says who hit whom (`physics.CONTACTS`).
- The goal: a disc of `goal_radius`, reached when the robot's centre is within `goal_reached_distance`
  of it. It is no physical shape: the laser does not see it (as in ARENA2D).

The world's state lives in one-env arrays (`bind`): its own after `load`, or a row of a batch
(`scene.SceneBuffers`), so `VectorArena` steps all its worlds in one compiled call and `advance` steps
this one alone through the same code.
"""

from __future__ import annotations

import math

import numpy as np

from common.arena import physics
from common.arena.movers import MoverState, model_code, mover_params
from common.arena.scenario import Scenario, generate_scenario
from common.config import BEHAVIOURS, Config
from common.geometry import (
    NO_DETECTION_ANGLE,
    NO_DETECTION_DISTANCE,
    nearest_clearance,
    range_and_bearing,
    wrap_angle,
)
from common.robot import MAX_ANGULAR_VELOCITY, MAX_LINEAR_VELOCITY

MOVER_CLASSES = ("obstacle", "human", "robot")
MOVER_CODE = {kind: code for code, kind in enumerate(MOVER_CLASSES)}  # codes in `ArenaWorld.mover_codes`


class ArenaWorld:
    """One arena. Build it, `load` a scenario (or `reset_stage` for a random one), then `advance`.

    Args:
        config: the Config (its `arena` section sets sizes, dt, substeps, mover behaviour).
        rng: the generator `reset_stage` draws scenarios from (the env's own seeded generator).
    """

    def __init__(self, config: Config, rng: np.random.Generator):
        self.config = config
        self.rng = rng
        arena = config.arena
        self.robot_radius = arena.robot_radius
        self.substeps = max(1, int(arena.physics_substeps))
        self.params = mover_params(config)  # the paper's models' parameters (`movers.P_*`)
        self.scenario: Scenario | None = None
        self.time = 0.0  # [s] simulated time since load

    # ---- building ------------------------------------------------------------------------
    def reset_stage(self, robot_pose: tuple[float, float, float] | None = None) -> Scenario:
        """Generate the stage's next random scenario from `self.rng` (robot at `robot_pose`, or the centre
        with a random heading) and load it."""
        scenario = generate_scenario(self.config, self.rng, robot_pose)
        self.load(scenario)
        return scenario

    def load(self, scenario: Scenario) -> None:
        """Replace the whole world by `scenario` (in fresh arrays of its own)."""
        self.scenario = scenario
        self.size = float(scenario.size)
        half = self.size / 2
        if scenario.walls:
            segments = [[float(v) for v in wall] for wall in scenario.walls]
        else:
            corners = [(-half, -half), (half, -half), (half, half), (-half, half)]
            segments = [[*corners[k], *corners[(k + 1) % 4]] for k in range(4)]
        self.wall_count = len(segments)
        circles: list[list[float]] = []
        for obstacle in scenario.obstacles:
            if obstacle.kind == "circle":
                circles.append([obstacle.center[0], obstacle.center[1], obstacle.radius])
            else:
                vertices = [tuple(v) for v in obstacle.vertices]
                n = len(vertices)
                segments.extend([*vertices[k], *vertices[(k + 1) % n]] for k in range(n))
        self.static_segments = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
        self.static_circles = np.asarray(circles, dtype=np.float64).reshape(-1, 3)
        movers = scenario.movers
        self.mover_codes = np.array([MOVER_CODE[m.kind] for m in movers], dtype=np.int64)
        self.mover_models = np.array([model_code(m) for m in movers], dtype=np.int64)
        state = MoverState(1, len(movers))
        state.write(0, movers, self.size, self.static_segments[: self.wall_count if scenario.walls else 0])
        all_circles = np.concatenate([self.static_circles, np.array(
            [[m.position[0], m.position[1], m.radius] for m in movers], dtype=np.float64).reshape(-1, 3)])
        pose = np.array([[float(v) for v in scenario.robot_pose]], dtype=np.float64)
        pose[0, 2] = wrap_angle(float(pose[0, 2]))
        self.bind(self.static_segments[None].copy(), all_circles[None].copy(), state, pose, np.zeros(1, np.int64))
        self.goal_x, self.goal_y = (float(v) for v in scenario.goal)
        self.time = 0.0
        self._contact[0] = physics.contact_at(self.x, self.y, self.robot_radius, self.static_segments,
                                              self.geometry()[1], len(self.static_circles), self.mover_models)

    def bind(self, segments: np.ndarray, circles: np.ndarray, state: MoverState, pose: np.ndarray,
             contact: np.ndarray) -> None:
        """Keep the world's state in these one-env arrays (views of a batch's row i, or its own), which
        already hold it: segments (1, S, 4), circles (1, C, 3) (static circles, then the movers), the
        movers' `state`, the robot's pose (1, 3) and its contact (1,). Valid until the next `load`."""
        n_static, n_movers = len(self.static_circles), len(self.mover_codes)
        self._segments, self._circles, self.mover_state, self._pose, self._contact = \
            segments, circles, state, pose, contact
        self._n_seg = np.array([len(self.static_segments)], dtype=np.int64)
        self._first = np.array([n_static], dtype=np.int64)
        self.mover_circles = circles[0, n_static : n_static + n_movers]  # [cx, cy, r] now, a view
        self.mover_velocities = state.velocity[0, :n_movers]  # [vx, vy] commanded over the last step, a view

    # ---- stepping ------------------------------------------------------------------------
    def advance(self, v: float, w: float, dt: float) -> bool:
        """Drive the robot with (v [m/s], w [rad/s]) for dt [s], move the movers (`physics.step`).

        The command is clamped to the Burger's limits (`common/robot.py`). Raises ValueError on a NaN or
        infinite command. Returns `robot_in_collision()`.
        """
        if not (math.isfinite(v) and math.isfinite(w)):
            raise ValueError(f"velocity command must be finite, got v={v}, w={w}")
        if self.scenario is None:
            raise RuntimeError("load() a scenario (or reset_stage()) before advance()")
        v = min(max(v, -MAX_LINEAR_VELOCITY), MAX_LINEAR_VELOCITY)
        w = min(max(w, -MAX_ANGULAR_VELOCITY), MAX_ANGULAR_VELOCITY)
        physics.step(self.mover_state, dt, self.substeps, np.array([v]), np.array([w]), self._pose,
                     self.robot_radius, self._segments, self._n_seg, self._circles, self._first, self.params,
                     self._contact)
        self.time += dt
        return self.robot_in_collision()

    # ---- reading -------------------------------------------------------------------------
    @property
    def x(self) -> float:
        return float(self._pose[0, 0])

    @property
    def y(self) -> float:
        return float(self._pose[0, 1])

    @property
    def theta(self) -> float:
        return float(self._pose[0, 2])

    @property
    def robot_pose(self) -> tuple[float, float, float]:
        """(x [m], y [m], theta [rad] in (-pi, pi])."""
        x, y, theta = self._pose[0].tolist()
        return x, y, theta

    @property
    def goal(self) -> tuple[float, float]:
        return self.goal_x, self.goal_y

    def goal_distance_angle(self) -> tuple[float, float]:
        """Distance [m] from the robot's centre to the goal and its angle [rad, (-pi, pi]] from the heading."""
        distance, angle = range_and_bearing(np.array([self.robot_pose]), np.array([self.goal]))
        return float(distance[0]), float(angle[0])

    def goal_reached(self) -> bool:
        dx, dy = self.goal_x - self.x, self.goal_y - self.y
        return dx * dx + dy * dy <= self.config.arena.goal_reached_distance ** 2

    def robot_in_collision(self) -> bool:
        """True when the last `advance` (or `load`) left the robot touching a wall, an obstacle or a mover."""
        return bool(self._contact[0])

    def contact(self) -> str:
        """Who hit whom on the last `advance` (or at `load`): a name of `physics.CONTACTS`, "none" if free."""
        return physics.CONTACTS[self.contact_code]

    @property
    def contact_code(self) -> int:
        """`contact()` as its code (the index in `physics.CONTACTS`)."""
        return int(self._contact[0])

    def geometry(self) -> tuple[np.ndarray, np.ndarray]:
        """What the laser sees: segments (S, 4) [x1, y1, x2, y2] (walls, polygon edges) and circles (C, 3)
        [cx, cy, r] (static circles, then the movers at their current positions), float64."""
        return self.static_segments, self._circles[0, : len(self.static_circles) + len(self.mover_codes)]

    def nearest(self, kind: str) -> tuple[float, float]:
        """(clearance [m], angle [rad] from the heading) of the nearest mover of `kind` ("human" | "robot");
        clearance = centre distance minus both radii. (NO_DETECTION_DISTANCE, NO_DETECTION_ANGLE) if none."""
        if kind not in ("human", "robot"):
            raise ValueError(f"unknown kind {kind!r}; allowed: human, robot")
        mask = self.mover_codes == MOVER_CODE[kind]
        if not mask.any():
            return NO_DETECTION_DISTANCE, NO_DETECTION_ANGLE
        offsets = self.mover_circles[None, :, :2] - np.array([self.x, self.y])
        clearance, bearing = nearest_clearance(offsets, mask[None], self.mover_circles[None, :, 2], self.robot_radius)
        return float(clearance[0]), wrap_angle(float(bearing[0]) - self.theta)

    def snapshot(self) -> dict:
        """Everything in the world now, JSON-able (for the live viewer and evaluation recordings); a
        social-force human also has its behaviour now (a curious one turns regular) and its group."""
        scenario = self.scenario
        return {
            "time": self.time,
            "size": self.size,
            "world": scenario.world if scenario else "arena",
            "walls": self.static_segments[: self.wall_count].tolist(),
            "obstacles": [o.to_dict() for o in scenario.obstacles] if scenario else [],
            "movers": self.movers(),
            "robot": {"x": self.x, "y": self.y, "theta": self.theta, "radius": self.robot_radius},
            "goal": {"x": self.goal_x, "y": self.goal_y, "radius": self.config.arena.goal_radius},
        }

    def movers(self) -> list[dict]:
        """The movers of `snapshot()` alone (the bridge's sim/state carries them at 10 Hz)."""
        scenario = self.scenario
        if scenario is None:
            return []
        circles, velocities = self.mover_circles.tolist(), self.mover_velocities.tolist()  # floats, not numpy's
        return [
            {
                "class": spec.kind,
                "radius": circles[k][2],
                "position": circles[k][:2],
                "velocity": velocities[k][:2],
                **({"behaviour": BEHAVIOURS[int(self.mover_state.behaviour[0, k])], "group": spec.group}
                   if spec.model == "social_force" and spec.kind == "human" else {}),
            }
            for k, spec in enumerate(scenario.movers)
        ]
