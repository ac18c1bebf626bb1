"""`VectorArena`: many arenas stepped at once — one batched laser cast per step, auto-reset in the same step.

The actors' workhorse. Per step, a few compiled calls over the whole batch: one moves every world's
movers and robot (`physics.step`, on the padded per-env state of `SceneBuffers`, `scene.py`), one casts
the lasers (`laser.cast_scans`), one does the goal geometry, the camera's detections (semantic inputs)
and their velocities, the true clearances and the observation packing (`_observe_kernel`), one the rewards
(`rewards.compute_rewards`) and one the episode totals. Python runs per env only for the draws of sensor
noise and for episode starts (`docs/benchmarks.md`, "Simulator speed": where the time goes).

Episode rules (issue 2, paper): terminated = goal reached or collision; truncated = timeout
(`arena.timeout_s` of simulated time). On every end the stage is re-randomized (`generate_scenario`):
after a collision or a timeout the robot restarts at the arena's centre (in a walled `arena.world`: a
random free place) with a random heading drawn from the env's generator; after reaching the goal it
keeps its pose and drives on towards a new goal (nothing is spawned on it).

Variety (issue 19, `common/arena/variety.py`): with `arena.variety_*` ranges set, every episode start draws the
episode's world (room, counts, speeds: inside `generate_scenario`) and then its sensors (laser noise level, the
camera's field of view, range, noise and dropout), which the env keeps in per-env arrays that the compiled
`_observe_kernel` indexes, so the step has no per-env Python for them; a camera with dropout draws one uniform
per mover slot and frame, after the detection noise. Off (the default) draws nothing.

Seeding: env i draws everything (scenarios, mover seeds, start headings, the episode's variety, laser and detection
noise, dropouts) from its own `np.random.default_rng(seed + i)`, so env i of `VectorArena(config, n, seed)` is
exactly the single `ArenaEnv` reset with seed `seed + i`, bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import gymnasium as gym
import numpy as np
from numba import njit

from common.arena import physics
from common.arena.actions import NUM_ACTIONS, action_velocities
from common.arena.detection import nearest_detections, track_velocities
from common.arena.laser import cast_scans, laser_poses
from common.arena.noise import apply_noise, noise_parameters, report_no_return_as_zero
from common.arena.observation import arena_layout, observation_bounds
from common.arena.readings import observed_ranges
from common.arena.rewards import EVENT_NAMES, avoidable_human_violation, compute_rewards
from common.arena.scenario import Scenario, stage_movers, stage_static_obstacles
from common.arena.scene import SceneBuffers
from common.arena.variety import base_sensors, draw_sensors, half_fov, largest, varies_sensors
from common.arena.world import ArenaWorld
from common.config import Config
from common.geometry import NO_DETECTION_DISTANCE

EPISODE_COUNTS = ("episode_collisions", "episode_human_violations", "episode_avoidable_human_violations",
                  "episode_robot_violations")
EPISODE_TOTALS = ("episode_return", "episode_length", *EPISODE_COUNTS)  # infos keys, see VectorArena


def fresh_seed() -> int:
    """A random root seed from OS entropy (used when no seed is given)."""
    return int(np.random.SeedSequence().generate_state(1, dtype=np.uint32)[0])


class VectorArena(gym.vector.VectorEnv):
    """`num_envs` arenas of `config.arena.stage`; env i seeded with `seed + i` (random root if None).

    A Gymnasium vector env with same-step autoreset (`AutoresetMode.SAME_STEP`), so Gymnasium's
    vector wrappers apply (e.g. `gymnasium.wrappers.vector.RecordEpisodeStatistics`).
    `reset(*, seed=None) -> (obs (N, D) float32, infos)`;
    `step(actions (N,) int in 0..6) -> (obs, rewards (N,) float32, terminated (N,) bool, truncated (N,) bool,
    infos)`, where infos holds (N,) arrays but for "events" and "final_obs":

    - "events": dict of EVENT_NAMES -> (N,) bool. An episode's outcome is the events of its last step:
      "goal" (success), "collision", "timeout".
    - "human_clearance", "robot_clearance": float64 [m], the true clearances whether the camera sees
      them or not, NO_DETECTION_DISTANCE when none.
    - "contact": (N,) int64, who hit whom on this step (`physics.CONTACTS` codes, 0 = none): a
      "collision" event is the robot's own (into a wall, obstacle, human or mover) or a mover's
      walking into it; rewards.py pays them `collision` and `struck`.
    - "goal_human_clearance": the clearance a robot standing on its goal would have to the nearest
      human, for `rewards.human_linger` and the avoidable share of the human-zone time.
    - "final_obs" (N, D): where an episode ended, its last observation, elsewhere the same as obs;
      "_final_obs": where an episode ended (Gymnasium's mask).
    - the per-episode totals `EPISODE_TOTALS`, the finished episode's where one ended, the running ones
      elsewhere: "episode_return" (float64, the sum of the float32 rewards), "episode_length" (steps),
      and the steps with a collision, a human violation, an avoidable human violation
      (`rewards.avoidable_human_violation`) and a robot violation (int64).

    `on_episode_end(i, world)`, if given, is called in `step` for every env whose episode ended, before
    its world is re-randomized, so the episode's final state can still be read (`learner.greedy_eval`
    records trajectories with it).
    """

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}

    def __init__(self, config: Config, num_envs: int, seed: int | None = None,
                 on_episode_end: Callable[[int, ArenaWorld], None] | None = None):
        config.validate()  # ConfigError naming what is allowed
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.config = config
        self.on_episode_end = on_episode_end
        arena = config.arena
        self.num_envs = n = int(num_envs)
        self.layout = arena_layout(arena)
        low, high = observation_bounds(config, self.layout)
        self.single_observation_space = gym.spaces.Box(low=low, high=high, dtype=np.float32)
        self.single_action_space = gym.spaces.Discrete(NUM_ACTIONS)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, n)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, n)
        self.seed = fresh_seed() if seed is None else int(seed)
        self.rngs = [np.random.default_rng(self.seed + i) for i in range(n)]
        self.worlds = [ArenaWorld(config, rng) for rng in self.rngs]
        self.dt = float(arena.dt)
        self.max_steps = max(1, int(round(arena.timeout_s / arena.dt)))
        # The sensors of each env's running episode (`variety.draw_sensors`; without variety the base settings'):
        # its laser noise level, and the camera's half field of view (inf: all around), range, noise std and
        # dropout probability, per-env arrays for `_observe_kernel`.
        self._sensors_vary = varies_sensors(arena)
        self._noise_levels = [arena.noise] * n
        levels = arena.variety_noise or [arena.noise]
        self._noisy = any(noise_parameters(level) != noise_parameters("none") for level in levels)
        sensors = base_sensors(arena)
        self._half_fov = np.full(n, half_fov(sensors.fov_deg))
        self._detection_range = np.full(n, sensors.range_m)
        self._detection_sigma = np.full(n, sensors.noise_std)
        self._dropout = np.zeros(n)
        self._draws_detection_noise = largest(arena, "detection_noise") > 0
        self._draws_dropouts = largest(arena, "detection_dropout") > 0
        movers = stage_movers(arena)
        obstacles = stage_static_obstacles(arena)
        self._scene = SceneBuffers(self.worlds, 4 + 6 * obstacles, obstacles + movers, movers,
                                   semantic=arena.stage in ("semantic", "crowd"))
        self._poses = self._scene.poses  # (N, 3), moved in place by `physics.step`
        self._goals = np.zeros((n, 2), dtype=np.float64)
        self._steps = np.zeros(n, dtype=np.int64)
        self._returns = np.zeros(n, dtype=np.float64)
        self._counts = np.zeros((len(EPISODE_COUNTS), n), dtype=np.int64)  # rows in EPISODE_COUNTS order
        self._previous_distance = np.zeros(n, dtype=np.float64)
        self._ranges = np.zeros((n, arena.num_beams), dtype=np.float32)
        self._laser_poses = np.zeros((n, 3), dtype=np.float64)
        self._needs_reset = True
        self._all = np.arange(n)
        self._noise_buffers: dict[tuple, np.ndarray] = {}
        self._no_noise = np.zeros((1, 1, 2))
        self._no_dropouts = np.ones((1, 1))
        # The motion inputs' per-env memory (observation.py's table), emptied at every episode start:
        # the previous frame of each class's detections (`detection.track_velocities`; a 1-slot dummy
        # without velocities), and the last `layout.history` steps' observed ranges, the last first.
        self._mover_at, self._velocity_at = self.layout.starts()
        slots = self._scene.circles.shape[1] if self.layout.velocities else 1
        self._tracks = (np.zeros((2, n, slots, 2)), np.zeros((2, n, slots, 2)), np.zeros((2, n, slots), dtype=bool),
                        np.zeros((2, n), dtype=np.int64))
        self._past = np.zeros((n, self.layout.history, arena.num_beams), dtype=np.float32)
        self._fresh = np.ones(n, dtype=bool)  # envs whose next observation is an episode's first

    # ---- episode starts ----------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Start a new episode in every env (robot at the centre); reseed env i with seed + i if seed given.
        There are no reset options (a given world: `load_scenario`)."""
        if options:
            raise ValueError(f"VectorArena.reset takes no options, got {sorted(options)}")
        if seed is not None:
            self.seed = int(seed)
            for i, world in enumerate(self.worlds):
                self.rngs[i] = world.rng = np.random.default_rng(self.seed + i)
        for i in range(self.num_envs):
            self._start_episode(i, None)
        self._needs_reset = False
        obs, human, robot = self._observe(None)[:3]
        self._previous_human, self._previous_robot = human, robot
        return obs, {"human_clearance": human, "robot_clearance": robot}

    def load_scenario(self, i: int, scenario: Scenario) -> np.ndarray:
        """Start env i's next episode in a given world (a set-up a test needs); returns its first observation.
        When that episode ends, env i goes back to its stage's random scenarios."""
        if self._needs_reset:
            raise RuntimeError("call reset() before load_scenario()")
        self._start_episode(i, None, scenario)
        obs, human, robot = self._observe(np.array([i]))[:3]
        self._previous_human[i], self._previous_robot[i] = human[0], robot[0]
        return obs[0]

    def _start_episode(
        self, i: int, robot_pose: tuple[float, float, float] | None, scenario: Scenario | None = None
    ) -> None:
        world = self.worlds[i]
        if scenario is None:
            world.reset_stage(robot_pose)
        else:
            world.load(scenario)
        self._scene.write(i)
        self._goals[i] = world.goal
        self._steps[i] = 0
        self._returns[i] = 0.0
        self._counts[:, i] = 0
        if self._sensors_vary:  # after the world's draws, from the same generator (variety.py)
            sensors = draw_sensors(self.config.arena, self.rngs[i])
            self._noise_levels[i] = sensors.noise
            self._half_fov[i] = half_fov(sensors.fov_deg)
            self._detection_range[i] = sensors.range_m
            self._detection_sigma[i] = sensors.noise_std
            self._dropout[i] = sensors.dropout
        self._previous_distance[i] = np.hypot(*(self._goals[i] - self._poses[i, :2]))
        self._tracks[3][:, i] = 0  # no previous detections
        self._fresh[i] = True  # no past scans

    # ---- the step ----------------------------------------------------------------------
    def step(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Advance every env by one control step with discrete `actions` (N,) in 0..6 (see actions.py)."""
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,):
            raise ValueError(f"expected {self.num_envs} actions (shape ({self.num_envs},)), got shape {actions.shape}")
        v, w = action_velocities(actions)  # within the Burger's limits (actions.py)
        dt = self.dt
        scene = self._scene
        physics.step(scene.movers, dt, self.worlds[0].substeps, v, w, scene.poses, self.config.arena.robot_radius,
                     scene.segments, scene.seg_counts, scene.circles, scene.first, self.worlds[0].params,
                     scene.contact)
        for world in self.worlds:
            world.time += dt
        contact = scene.contact.copy()
        collided = contact != physics.NONE

        obs, human, robot, distance, angle, goal_human = self._observe(None)
        reached = distance <= self.config.arena.goal_reached_distance
        self._steps += 1
        timed_out = self._steps >= self.max_steps
        rewards, events = compute_rewards(
            self.config.rewards, reached, collided, timed_out, self._previous_distance, distance, angle,
            human, robot, self._previous_human, self._previous_robot, goal_human,
            np.isin(contact, physics.MOVER_CAUSED),
        )
        self._previous_distance = distance
        self._previous_human, self._previous_robot = human, robot
        totals = self._add_to_totals(rewards, events, goal_human)
        terminated = events["goal"] | events["collision"]
        truncated = events["timeout"]
        done = terminated | truncated
        final_obs = obs
        if done.any():
            final_obs = obs.copy()
            ended = np.flatnonzero(done)
            for i in ended.tolist():
                if self.on_episode_end is not None:
                    self.on_episode_end(i, self.worlds[i])
                keep_pose = self.worlds[i].robot_pose if events["goal"][i] else None
                self._start_episode(i, keep_pose)
            obs[ended], human_start, robot_start = self._observe(ended)[:3]
            self._previous_human = self._previous_human.copy()
            self._previous_robot = self._previous_robot.copy()
            self._previous_human[ended] = human_start
            self._previous_robot[ended] = robot_start
            # The clearances describe the step that was taken, so they stay those of the final state.
        infos = {
            "events": events,
            "human_clearance": human,
            "robot_clearance": robot,
            "goal_human_clearance": goal_human,
            "contact": contact,
            "final_obs": final_obs,
            "_final_obs": done,
            **totals,
        }
        return obs, rewards, terminated, truncated, infos

    def _add_to_totals(self, rewards: np.ndarray, events: dict, goal_human: np.ndarray) -> dict[str, np.ndarray]:
        """Count this step into the running episode totals; returns a copy of each (`EPISODE_TOTALS`)."""
        human = events["human_violation"]
        avoidable = avoidable_human_violation(self.config.rewards, human, goal_human)
        _add_step(self._returns, self._counts, rewards, events["collision"], human, avoidable,
                  events["robot_violation"])
        counts = self._counts.copy()
        totals = {"episode_return": self._returns.copy(), "episode_length": self._steps.copy()}
        totals.update(zip(EPISODE_COUNTS, counts, strict=True))
        return totals

    # ---- observations ------------------------------------------------------------------
    def _observe(self, idx: np.ndarray | None) -> tuple[np.ndarray, ...]:
        """Observations, human and robot clearances, goal distances and angles, and the goal's human
        clearances (`_observe_kernel`) of all envs (idx None) or of envs `idx`."""
        arena = self.config.arena
        scene = self._scene
        if idx is None:
            lasers = laser_poses(self._poses, arena.laser_offset_x, out=self._laser_poses)
            ranges = cast_scans(
                lasers, scene.segments, scene.seg_counts, scene.circles, scene.circ_counts,
                arena.num_beams, arena.range_min, arena.range_max, out=self._ranges,
            )
            envs = self._all
        else:
            ranges = cast_scans(
                laser_poses(self._poses[idx], arena.laser_offset_x), scene.segments[idx], scene.seg_counts[idx],
                scene.circles[idx], scene.circ_counts[idx], arena.num_beams, arena.range_min, arena.range_max,
            )
            envs = idx
        if self._noisy:
            for row, i in enumerate(envs.tolist()):
                apply_noise(ranges[row], self._noise_levels[i], self.rngs[i], arena.range_min, arena.range_max)
        if arena.no_return_zero:
            # The LDS-01's zeros, read back as the deployed packer reads them (so training sees what it sees).
            report_no_return_as_zero(ranges, arena.range_max)
            observed_ranges(ranges, arena.range_min, arena.range_max, arena.range_min, arena.range_max, out=ranges)
        semantic = scene.has_semantic_movers
        noise = self._detection_noise(envs) if semantic and self._draws_detection_noise else self._no_noise
        dropouts = self._dropout_draws(envs) if semantic and self._draws_dropouts else self._no_dropouts
        n = len(envs)
        obs = np.empty((n, self.layout.size), dtype=np.float32)
        outputs = np.empty((5, n))  # human, robot, distance, angle, goal_human
        layout = self.layout
        _observe_kernel(
            envs, self._poses, self._goals, ranges, scene.circles, scene.human_mask, scene.robot_mask, noise,
            semantic, noise is not self._no_noise, self._detection_sigma, self._half_fov, self._detection_range,
            dropouts is not self._no_dropouts, self._dropout, dropouts, arena.robot_radius, layout.goal.start,
            self._mover_at, self._velocity_at, self._tracks, self.dt, arena.velocity_gate_speed,
            arena.velocity_smoothing, obs, outputs,
        )
        if layout.history:
            self._add_history(envs, ranges, obs)
        return obs, *outputs

    def _add_history(self, envs: np.ndarray, ranges: np.ndarray, obs: np.ndarray) -> None:
        """Write the past scans' differences into `obs` (rows of `envs`), then make `ranges` the last past scan;
        an episode's first observation takes its own scan as its past (differences 0)."""
        past = self._past[envs]
        fresh = self._fresh[envs]
        past[fresh] = ranges[fresh, None]
        obs[:, self.layout.history_slice] = (past - ranges[:, None]).reshape(len(envs), -1)
        self._past[envs, 1:] = past[:, :-1]
        self._past[envs, 0] = ranges
        self._fresh[envs] = False

    def _detection_noise(self, envs: np.ndarray) -> np.ndarray:
        """(len(envs), C, 2) standard normal draws, row by row from each env's generator (the stream of
        `rng.normal(0, sigma)` per env, scaled in `_observe_kernel`)."""
        shape = (len(envs), *self._scene.circles.shape[1:2], 2)
        noise = self._noise_buffers.get(shape)
        if noise is None:
            noise = self._noise_buffers[shape] = np.empty(shape)
        for row, i in enumerate(envs.tolist()):
            self.rngs[i].standard_normal(out=noise[row])
        return noise

    def _dropout_draws(self, envs: np.ndarray) -> np.ndarray:
        """(len(envs), C) uniform draws in [0, 1), row by row from each env's generator after its detection
        noise: slot c of env i is missed on this frame when its draw is below the env's dropout probability."""
        shape = (len(envs), self._scene.circles.shape[1])
        draws = self._noise_buffers.get(shape)
        if draws is None:
            draws = self._noise_buffers[shape] = np.empty(shape)
        for row, i in enumerate(envs.tolist()):
            self.rngs[i].random(out=draws[row])
        return draws

    def snapshot(self, i: int) -> dict:
        """`ArenaWorld.snapshot()` of env i (for viewers)."""
        return self.worlds[i].snapshot()


@njit(cache=True)
def _observe_kernel(envs, poses, goals, ranges, circles, humans, robots, noise, semantic, noisy, sigma, half_fov,
                    detection_range, dropping, dropout, dropouts, robot_radius, goal_at, mover_at, velocity_at, tracks,
                    dt, gate_speed, smoothing, obs, outputs):
    """The per-step observation arithmetic of envs `envs`, compiled (on the actors' hot path this
    replaced ~300 us of numpy calls per step of 16 envs), exactly as the numpy functions it stands for
    compute it (`tests/arena/test_vector.py` checks it against them):

    - goal distance and angle: `geometry.range_and_bearing`;
    - `semantic`: each mover's centre in the robot frame (`geometry.to_robot_frame`), the camera's view
      (`detection.detect`: within env i's `detection_range[i]`, within `half_fov[i]` of the heading (inf: all
      around), where `dropping` not missed (its uniform draw `dropouts[row, slot]` below `dropout[i]`), the
      report `noisy` with `sigma[i]` times the standard normal draws `noise`), the true nearest
      clearances (`geometry.nearest_clearance`), and of each class's seen reports (in slot order, as the
      bridge publishes them) the velocities (`detection.track_velocities`, where the layout has them) and
      the nearest rows (`detection.nearest_detections`);
    - the clearance a robot standing on its goal would have to the nearest human (`rewards.human_linger`);
    - the observation rows (`observation.ObservationLayout.pack`, but for the history, which `_observe`
      adds): the `ranges` of row r, the goal at index `goal_at`, class c's j-th nearest seen mover at
      `mover_at[c, j]`, its velocity at `velocity_at[c, j]` (-1: not in the layout).

    `tracks` (previous, previous velocity, previous tracked, previous count), indexed [class, env, ...]:
    each env's previous frame for `track_velocities` (count 0: an episode's first frame), replaced here
    by this one's where the layout has velocities.
    `outputs` (5, len(envs)) gets the true human and robot clearances, goal distances, goal angles and
    the goal's human clearances."""
    two_pi = 2.0 * math.pi
    previous, previous_velocity, previous_tracked, previous_count = tracks
    slots = circles.shape[1]
    seen = np.empty((2, slots, 2))
    seen_radii = np.empty((2, slots))
    counts = np.zeros(2, dtype=np.int64)
    k = mover_at.shape[1]
    for row in range(envs.shape[0]):
        i = envs[row]
        x, y, theta = poses[i, 0], poses[i, 1], poses[i, 2]
        gx, gy = goals[i, 0], goals[i, 1]
        dx, dy = gx - x, gy - y
        distance = math.hypot(dx, dy)
        angle = math.pi - ((math.pi - (math.atan2(dy, dx) - theta)) % two_pi)  # geometry.wrap_angle
        human = robot = goal_human = NO_DETECTION_DISTANCE
        counts[:] = 0
        if semantic:
            c, s = math.cos(theta), math.sin(theta)
            best_human = best_robot = best_goal = np.inf
            for slot in range(slots):
                is_human, is_robot = humans[i, slot], robots[i, slot]
                if not (is_human or is_robot):
                    continue
                cx, cy, radius = circles[i, slot, 0], circles[i, slot, 1], circles[i, slot, 2]
                ox, oy = cx - x, cy - y
                rx, ry = c * ox + s * oy, -s * ox + c * oy
                gap = math.hypot(rx, ry) - radius - robot_radius
                visible = math.hypot(rx, ry) <= detection_range[i]
                if visible and half_fov[i] < math.inf:
                    visible = abs(math.atan2(ry, rx)) <= half_fov[i]
                if visible and dropping:
                    visible = not dropouts[row, slot] < dropout[i]
                if noisy:
                    rx += noise[row, slot, 0] * sigma[i]
                    ry += noise[row, slot, 1] * sigma[i]
                cls = 0 if is_human else 1
                if visible:
                    seen[cls, counts[cls], 0] = rx
                    seen[cls, counts[cls], 1] = ry
                    seen_radii[cls, counts[cls]] = radius
                    counts[cls] += 1
                if is_human:
                    if gap < best_human:
                        best_human = human = gap
                    goal_gap = math.hypot(cx - gx, cy - gy) - radius - robot_radius
                    if goal_gap < best_goal:
                        best_goal = goal_human = goal_gap
                elif gap < best_robot:
                    best_robot = robot = gap
        for b in range(ranges.shape[1]):
            obs[row, b] = ranges[row, b]
        obs[row, goal_at] = distance
        obs[row, goal_at + 1] = angle
        for cls in range(2):
            if mover_at[cls, 0] < 0:
                continue
            m = counts[cls]
            reported = seen[cls, :m]
            if velocity_at[cls, 0] >= 0:
                world, world_velocity, tracked, velocity = track_velocities(
                    previous[cls, i], previous_velocity[cls, i], previous_tracked[cls, i], previous_count[cls, i],
                    reported, poses[i], dt, gate_speed, smoothing)
                previous[cls, i, :m] = world
                previous_velocity[cls, i, :m] = world_velocity
                previous_tracked[cls, i, :m] = tracked
                previous_count[cls, i] = m
            else:
                velocity, tracked = np.zeros((m, 2)), np.zeros(m, dtype=np.bool_)
            table = nearest_detections(reported, seen_radii[cls, :m], robot_radius, velocity, tracked, k)
            for j in range(k):
                if mover_at[cls, j] >= 0:
                    obs[row, mover_at[cls, j]] = table[j, 0]
                    obs[row, mover_at[cls, j] + 1] = table[j, 1]
                if velocity_at[cls, j] >= 0:
                    for col in range(3):
                        obs[row, velocity_at[cls, j] + col] = table[j, 2 + col]
        outputs[0, row] = human
        outputs[1, row] = robot
        outputs[2, row] = distance
        outputs[3, row] = angle
        outputs[4, row] = goal_human


@njit(cache=True)
def _add_step(returns, counts, rewards, collision, human, avoidable, robot):
    # compiled: four bool-into-int64 numpy additions cost ~10 us a step, this well under 2 us
    for i in range(returns.shape[0]):
        returns[i] += rewards[i]
        counts[0, i] += collision[i]
        counts[1, i] += human[i]
        counts[2, i] += avoidable[i]
        counts[3, i] += robot[i]


__all__ = ["VectorArena", "EVENT_NAMES", "EPISODE_TOTALS"]
