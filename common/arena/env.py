"""`ArenaEnv`: one ARENA2D-style arena as a Gymnasium env (ids `arenaz/Arena-{Static,Dynamic,Semantic,Crowd}-v0`).

## Description
A Turtlebot3 Burger (a disc of 0.11 m) drives in a 4 m x 4 m walled arena towards a goal disc, among
static obstacles (`static`), plus moving round obstacles (`dynamic`), or plus humans and other robots
(`semantic`); `crowd` (issue 18): social-force people, alone and in groups, other robots and static
obstacles in an 8 m room (`common/arena/social_force.py`). The stage is re-randomized every
episode. Kästner, Marx, Lambrecht, CASE 2020.

## Action Space
`Discrete(7)`: the paper's seven (v, w) actions, Forward, Backwards, Stop, Left, Right, Strong Left
and Strong Right; the table with their velocities: `common/arena/actions.py`.

## Observation Space
`Box(float32)` of `layout.size` values (`common/arena/observation.py` owns the layout):

| index             | observation                                | min                 | max      |
|-------------------|--------------------------------------------|---------------------|----------|
| 0..359            | laser range, beam i at i deg CCW from ahead | range_min 0.12 m    | range_max 3.5 m |
| 360               | goal distance [m]                          | 0                   | 1.5 x size |
| 361               | goal angle [rad], CCW positive             | -pi                 | pi       |
| 362, 363 (semantic) | nearest human: clearance [m], angle [rad] | -(radii)            | 10 m, pi |
| 364, 365 (semantic) | nearest other robot: clearance, angle    | -(radii)            | 10 m, pi |

The semantic inputs are the onboard camera's detections (`common/arena/detection.py`): movers within
half of `arena.detection_fov_deg` (360 deg: all around) of the heading and `arena.detection_range`
(3.5 m), with noisy positions (`arena.detection_noise`, 0.05 m); 10 m and 0 rad mean "none seen". Laser noise
(`arena.noise`: none, low, medium, high) and detection noise come from the env's seeded generator.
These are the paper's inputs, the default; the motion inputs (issue 19: more nearest movers, their
velocities, past scans; `arena.observed_humans`, `observed_robots`, `observed_velocities`, `scan_history`)
are appended after them, as observation.py's table says, and start afresh with every episode.

## Rewards
The paper's table with this project's departures; the table and its rules: `common/arena/rewards.py`.

## Starting State
`reset(seed=s)`: the robot at the arena's centre with a random heading, a new random stage (in a walled
`arena.world`, docs/worlds.md: at a random free place, here and for every "centre" below). After an
episode ends, `reset()` (no seed) continues: after a collision or timeout the robot restarts at the
centre; after reaching the goal it stays where it is and gets a new goal (the stage re-randomized
around it). `reset()` in the middle of an episode restarts at the centre.

## Episode End
1. Termination: goal reached (robot centre within 0.15 m of the goal).
2. Termination: collision with a wall, an obstacle, a human or a robot.
3. Truncation: `arena.timeout_s` (100 s) of simulated time, 1000 steps at dt 0.1 s.

`info` of every step: "events" {goal, collision, timeout, human_violation, robot_violation} as bools,
"human_clearance" and "robot_clearance" [m]: the true clearances, seen or not (10 when none); "contact":
who hit whom (`common/arena/physics.py`'s CONTACTS, "none" when free).

## Arguments
`ArenaEnv(config: Config | None = None, stage: str | None = None, render_mode=None)`; `stage`
overrides `config.arena.stage`. Reset with seed s gives exactly the transitions of env i of
`VectorArena(config, n, seed=s - i)`.

>>> env = ArenaEnv(stage="static")
>>> obs, info = env.reset(seed=0)
>>> obs.shape
(362,)
"""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np

from common.arena.actions import NUM_ACTIONS, action_velocities
from common.arena.observation import arena_layout, observation_bounds
from common.arena.physics import CONTACTS
from common.arena.rewards import EVENT_NAMES
from common.arena.vector import VectorArena, fresh_seed
from common.config import Config


class ArenaEnv(gym.Env):
    """One arena (see the module docstring). A thin shell over a one-env `VectorArena`."""

    metadata = {"render_modes": [], "render_fps": 10}

    def __init__(self, config: Config | None = None, stage: str | None = None, render_mode=None):
        config = copy.deepcopy(config) if config is not None else Config()
        if stage is not None:
            config.arena.stage = stage
        config.validate()
        if render_mode is not None:
            raise ValueError(f"unknown render_mode {render_mode!r}; allowed: None (use world snapshots to view)")
        self.render_mode = None
        self.config = config
        self.layout = arena_layout(config.arena)
        self.action_space = gym.spaces.Discrete(NUM_ACTIONS)
        low, high = observation_bounds(config, self.layout)
        self.observation_space = gym.spaces.Box(low=low, high=high, dtype=np.float32)
        self._core: VectorArena | None = None
        self._pending: np.ndarray | None = None  # first observation of the episode that auto-started

    @property
    def world(self):
        """The underlying `ArenaWorld` (after the first reset)."""
        return None if self._core is None else self._core.worlds[0]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is None and self._core is None:
            seed = fresh_seed()
        if seed is not None:
            if self._core is None:
                self._core = VectorArena(self.config, 1, seed=seed)
            obs, infos = self._core.reset(seed=seed)
            self._np_random = self._core.rngs[0]
            self._np_random_seed = int(seed)
            self._pending = None
            return obs[0], self._info(infos, 0)
        if self._pending is not None:
            obs, self._pending = self._pending, None
            world = self._core.worlds[0]
            return obs, {"human_clearance": world.nearest("human")[0], "robot_clearance": world.nearest("robot")[0]}
        obs, infos = self._core.reset()
        return obs[0], self._info(infos, 0)

    def step(self, action):
        if self._core is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            action_velocities(np.array([action]))  # raises, naming the allowed actions
            raise ValueError(f"action must be an integer in 0..{NUM_ACTIONS - 1}, got {action!r}")
        obs, rewards, terminated, truncated, infos = self._core.step(np.array([int(action)]))
        info = self._info(infos, 0)
        if terminated[0] or truncated[0]:
            self._pending = obs[0]
            obs = infos["final_obs"]
        else:
            self._pending = None
        return obs[0], float(rewards[0]), bool(terminated[0]), bool(truncated[0]), info

    @staticmethod
    def _info(infos: dict, i: int) -> dict:
        info = {
            "human_clearance": float(infos["human_clearance"][i]),
            "robot_clearance": float(infos["robot_clearance"][i]),
        }
        if "events" in infos:
            info["events"] = {name: bool(infos["events"][name][i]) for name in EVENT_NAMES}
            info["contact"] = CONTACTS[int(infos["contact"][i])]
        return info
