"""The one configuration object of arenaz.

Every default of every process lives here, as a field of a small dataclass: its comment says what it
is and its unit, and `setting(...)` declares the values it may take, which `Config.validate` checks:
every number has a declared range, and every range refuses NaN and the infinities.
The defaults are the paper's values (Kästner, Marx, Lambrecht, CASE 2020) where it gives one; where
they depart from it, and how every default was found, is in docs/experiments.md.
A `Config` loads from TOML (`Config.from_toml(path)`), is overridden from the command line with
`--set section.field=value` (see `apply_overrides`), and is written into every run folder
(`Config.to_toml()`), so a run is reproducible from its folder alone.

Sections: `arena` (the simulator), `rewards`, `network`, `actor`, `replay`, `learner`, `schedule`, `zenoh`,
`bridge`, `dwa`, `nav`, `evaluation`, `view`.

>>> Config().validate().arena.stage
'static'
>>> apply_overrides(Config(), ["arena.dt=0"]).validate()
Traceback (most recent call last):
...
common.config.ConfigError: arena.dt must be > 0 and <= 1, got 0.0
"""

from __future__ import annotations

import dataclasses
import math
import operator
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.robot import (
    CMD_VEL_SCALE,
    DXL_UNITS_PER_MPS,
    FIRMWARE_MAX_ANGULAR_VELOCITY,
    FIRMWARE_MAX_LINEAR_VELOCITY,
    MAX_ANGULAR_VELOCITY,
    MAX_LINEAR_VELOCITY,
    MAX_WHEEL_UNITS,
    WHEEL_SEPARATION,
)

STAGES = ("static", "dynamic", "semantic", "crowd")  # crowd: issue 18, social-force people (scenario.py)
CURRICULUM_STAGES = ("static", "dynamic", "semantic")  # the paper's curriculum, in order
CURRICULUM = "curriculum"  # the training stage that runs CURRICULUM_STAGES in turn (learner/schedule.py)
HUMAN_MODELS = ("waypoint", "social_force")  # the paper's walkers (movers.py); social_force.py
BEHAVIOURS = ("regular", "impassive", "scared", "curious")  # of social-force humans (social_force.py)
WORLDS = ("arena", "corridor", "rooms", "map")  # the static worlds (common/arena/worlds.py)
NOISE_LEVELS = ("none", "low", "medium", "high")


def setting(default: Any = dataclasses.MISSING, *, factory: Any = None, gt: float | None = None,
            ge: float | None = None, lt: float | None = None, le: float | None = None,
            choices: tuple | None = None) -> Any:
    """A config field with its default and the values it may take: numbers within the bounds given
    (`gt` >, `ge` >=, `lt` <, `le` <=), or one of `choices`; for a list, every element."""
    allowed = {k: v for k, v in (("gt", gt), ("ge", ge), ("lt", lt), ("le", le), ("choices", choices))
               if v is not None}
    if factory is not None:
        return field(default_factory=factory, metadata=allowed)
    return field(default=default, metadata=allowed)


@dataclass
class RewardConfig:
    """The reward table (common/arena/rewards.py has the table and its rules)."""

    goal: float = setting(100.0, ge=0, le=1e6)  # reward for reaching the goal (the episode ends)
    towards: float = setting(0.1, ge=0, le=1e6)  # reward per step moving towards the goal (within towards_angle_deg)
    away: float = setting(-0.2, ge=-1e6, le=0)  # reward per step not moving towards the goal
    towards_angle_deg: float = setting(30.0, ge=0, le=180)  # [deg] largest |goal angle| that counts as towards
    # reward for hitting a wall, an obstacle or a mover (the episode ends)
    collision: float = setting(-100.0, ge=-1e6, le=0)
    # reward when a mover walks into the robot whose own move touched nothing (common/arena/physics.py's
    # MOVER_CAUSED: human_into_robot, moving_obstacle_into_robot, other_robot_into_robot; the episode ends
    # too): half the collision's, since the contact is not the robot's doing, yet a robot that keeps clear of
    # impassive people is not struck
    struck: float = setting(-50.0, ge=-1e6, le=0)
    # penalty for a clearance to a human below human_safety_distance
    human_violation: float = setting(-10.0, ge=-1e6, le=0)
    # penalty for a clearance to a robot below robot_safety_distance
    robot_violation: float = setting(-10.0, ge=-1e6, le=0)
    human_safety_distance: float = setting(0.7, ge=0, le=10)  # [m] clearance = centre distance minus both radii
    robot_safety_distance: float = setting(0.2, ge=0, le=10)  # [m]
    # When a violation penalty is charged: "enter" once, on the step that enters a zone; "step" on every
    # step inside (the paper's table read per step).
    violation_penalty: str = setting("enter", choices=("enter", "step"))
    violation_stay_share: float = setting(0.0, ge=0, le=1)  # with "enter": share of the penalty per further step inside
    # Penalty per step inside a human's zone while the goal lies outside every human's zone; 0 = none
    human_linger: float = setting(0.0, ge=-1e6, le=0)


@dataclass
class ArenaConfig:
    """The simulated world: arena, robot, laser, stage contents, episodes."""

    stage: str = setting("static", choices=STAGES)  # the stage every episode is drawn from
    size: float = setting(4.0, gt=0, le=100)  # [m] side of the square arena, walls on its border
    # The static world (common/arena/worlds.py): "arena" the open square; "corridor" and "rooms" floor plans
    # generated in the square (common/arena/floorplans.py); "map" the occupancy-grid map at map_path, which
    # must lie inside the square (set size to hold it)
    world: str = setting("arena", choices=WORLDS)
    map_path: str = ""  # world "map": its ROS map_server YAML file (e.g. maps/office.yaml); empty otherwise
    corridor_width: float = setting(1.6, gt=0, le=100)  # [m] world "corridor": wide enough to pass a person
    rooms_per_side: int = setting(2, ge=1, le=10)  # world "rooms": a plan of rooms_per_side x rooms_per_side
    door_width: float = setting(0.8, gt=0, le=10)  # [m] world "rooms": an office door's clear width
    dt: float = setting(0.1, gt=0, le=1)  # [s] simulated time per control step
    physics_substeps: int = setting(2, ge=1, le=100)  # mover physics steps per control step (physics.py)
    timeout_s: float = setting(100.0, gt=0, le=86400)  # [s] simulated time before an episode is truncated
    # Robot (Turtlebot3 Burger)
    robot_radius: float = setting(0.11, gt=0, le=1)  # [m] collision radius
    # Goal
    goal_radius: float = setting(0.05, ge=0, le=1)  # [m] radius of the goal disc
    goal_reached_distance: float = setting(0.15, gt=0, le=10)  # [m] robot-goal centre distance that counts as reached
    goal_distance_min: float = setting(0.5, ge=0, le=150)  # [m] least distance of a new goal from the robot
    goal_distance_max: float = setting(2.5, gt=0, le=150)  # [m] largest distance of a new goal; >= goal_distance_min
    # Laser (LDS-01)
    num_beams: int = setting(360, ge=1, le=3600)  # beams per scan, evenly spaced, beam 0 straight ahead
    range_min: float = setting(0.12, ge=0, le=100)  # [m] a nearer hit reads this
    range_max: float = setting(3.5, gt=0, le=100)  # [m] a beam that hits nothing reads this; > range_min
    noise: str = setting("none", choices=NOISE_LEVELS)  # named laser noise level (common/arena/noise.py)
    # a beam with no return (nothing within range_max, or dropped by the noise) reads 0.0 in the simulated
    # scan, as the LDS-01 driver reports it, instead of range_max; observations read it as no return either way
    no_return_zero: bool = False
    # [m] the laser (base_scan) ahead of the robot's centre (base_footprint) along its heading: the Burger's
    # URDF puts it 0.032 m behind; the simulated laser casts from there, and the observation's ranges are its
    laser_offset_x: float = setting(-0.032, ge=-1, le=1)
    spawn_clearance: float = setting(0.25, ge=0, le=10)  # [m] free margin around robot and goal (beyond both shapes)
    # static stage
    num_static_obstacles: int = setting(8, ge=0, le=1000)
    obstacle_size_min: float = setting(0.05, gt=0, le=10)  # [m] least half-extent / radius of a static obstacle
    obstacle_size_max: float = setting(0.4, gt=0, le=10)  # [m] largest; >= obstacle_size_min
    obstacle_circle_fraction: float = setting(0.25, ge=0, le=1)  # share of circles (the rest: 3-6-gons)
    # dynamic stage
    num_dynamic_obstacles: int = setting(4, ge=0, le=1000)
    dynamic_obstacle_radius: float = setting(0.15, gt=0, le=10)  # [m]
    dynamic_obstacle_speed: float = setting(0.08, ge=0, le=10)  # [m/s]
    dynamic_obstacle_turn_rate: float = setting(0.1, ge=0, le=1)  # probability per step of a U(+-30 deg) turn
    # semantic stage
    num_humans: int = setting(1, ge=0, le=1000)
    human_radius: float = setting(0.2, gt=0, le=10)  # [m]
    human_speed: float = setting(0.1, ge=0, le=10)  # [m/s]
    human_stop_rate: float = setting(0.05, ge=0, le=1)  # probability per control step that a walking human stops
    human_stop_duration_s: float = setting(2.0, ge=0, le=3600)  # [s]
    num_robots: int = setting(2, ge=0, le=1000)  # other robots
    other_robot_radius: float = setting(0.11, gt=0, le=10)  # [m]
    other_robot_speed: float = setting(0.1, ge=0, le=10)  # [m/s]
    # probability per control step of a new turn rate U(+-1 rad/s)
    other_robot_turn_change_rate: float = setting(0.1, ge=0, le=1)
    # Humans of every stage with humans (semantic, crowd)
    # "stage": the stage's own (semantic: the paper's waypoint walkers; crowd: social force)
    human_model: str = setting("stage", choices=("stage", *HUMAN_MODELS))
    # [m/s] preferred speeds of social-force humans, uniform in [min, max] (a group walks at one); the
    # defaults keep the crowd stage solvable at the Burger's 0.22 m/s (docs/experiments.md)
    human_speed_min: float = setting(0.5, ge=0, le=10)
    human_speed_max: float = setting(1.0, ge=0, le=10)  # >= human_speed_min
    # shares of the BEHAVIOURS (regular, impassive, scared, curious) social-force humans are drawn from
    human_behaviours: list[float] = setting(factory=lambda: [0.7, 0.1, 0.1, 0.1], ge=0, le=1)
    # crowd stage: social-force humans alone and in groups, other robots and static obstacles in a larger room
    crowd_size: float = setting(8.0, gt=0, le=100)  # [m] side of the crowd stage's square room
    crowd_num_humans: int = setting(6, ge=0, le=1000)
    crowd_num_groups: int = setting(2, ge=0, le=500)  # groups of 2-3 among crowd_num_humans; the rest walk alone
    crowd_num_robots: int = setting(2, ge=0, le=1000)  # other robots
    crowd_num_static_obstacles: int = setting(8, ge=0, le=1000)
    # The onboard camera's detections of humans and robots (common/arena/detection.py): the semantic inputs
    detection_fov_deg: float = setting(360.0, gt=0, le=360)  # [deg] field of view centred on the heading
    detection_range: float = setting(3.5, ge=0, le=150)  # [m] robot centre to mover centre
    detection_noise: float = setting(0.05, ge=0, le=10)  # [m] std of the reported positions, per axis
    # Observation layout: None = the stage's own (semantic inputs only on `semantic`); True = the semantic
    # layout on every stage (the curriculum); False = never the semantic inputs
    semantic_observation: bool | None = None
    # Motion inputs (issue 19; common/arena/observation.py's table): one scan cannot tell which way anything
    # moves. The defaults are the paper's layout (one nearest human and robot, no velocities, no history), so
    # its models and every shipped one keep their inputs. The counts and velocities apply to semantic layouts.
    observed_humans: int = setting(1, ge=1, le=16)  # nearest seen humans given to the network (ARENA2D: 3)
    observed_robots: int = setting(1, ge=1, le=16)  # nearest seen other robots given to the network
    # each given mover's velocity in the robot frame, estimated from consecutive detections (detection.py)
    observed_velocities: bool = False
    # [m/s] fastest mover a detection is matched to the previous frame's for: within this speed times the
    # frame interval; above a walker's 1 m/s plus the detection noise's jitter (0.05 m per axis, per frame)
    velocity_gate_speed: float = setting(3.0, gt=0, le=50)
    # share of the previous estimate a matched detection's velocity keeps (exponential smoothing), against
    # the noise of a difference of two noisy positions; 0 = the raw difference
    velocity_smoothing: float = setting(0.5, ge=0, lt=1)
    scan_history: int = setting(0, ge=0, le=16)  # past scans given, as differences to the current one
    # Variety (issue 19): per-episode randomization for robustness. Each new episode of every env draws these
    # settings from that env's own seeded generator (common/arena/variety.py). Empty = off: the base setting
    # above holds in every episode (the default, so the shipped models' episodes stay bit for bit the same).
    # A number's range is [lo, hi], drawn uniformly (counts: lo..hi inclusive), with the base setting's bounds.
    # They live in the arena section, as the settings they vary do: `--set arena.variety_X=[lo, hi]` and
    # a model's stored config carry them, and what a world draws ends up in its Scenario (room size, counts,
    # speeds), what a sensor draws in the env's per-env sensor arrays (VectorArena).
    # Training draws from them; every greedy evaluation plays the stage without them (variety.without_variety).
    variety_size: list[float] = setting(factory=list, gt=0, le=100)  # [m] the stage's room side (crowd: crowd_size)
    # static obstacles of the stage (crowd: crowd_num_static_obstacles)
    variety_num_static_obstacles: list[int] = setting(factory=list, ge=0, le=1000)
    # humans of the stage (crowd: crowd_num_humans)
    variety_num_humans: list[int] = setting(factory=list, ge=0, le=1000)
    # the room's shape: static worlds (see `world`) one is drawn from per episode, each equally likely; "map"
    # is not among them (arena.map_path belongs to world "map" alone)
    variety_world: list[str] = setting(factory=list, choices=("arena", "corridor", "rooms"))
    # factor on every human's speed (human_speed; human_speed_min and human_speed_max of social-force humans)
    variety_human_speed_scale: list[float] = setting(factory=list, ge=0, le=10)
    # share of social-force humans that are not "regular" (impassive, scared, curious in human_behaviours'
    # proportions, equal where those are all 0): how unusual an episode's people behave
    variety_unusual_behaviour: list[float] = setting(factory=list, ge=0, le=1)
    # laser noise levels, one drawn per episode, each equally likely (a level named twice counts twice)
    variety_noise: list[str] = setting(factory=list, choices=NOISE_LEVELS)
    variety_detection_fov_deg: list[float] = setting(factory=list, gt=0, le=360)  # [deg] the camera's field of view
    variety_detection_range: list[float] = setting(factory=list, ge=0, le=150)  # [m] the camera's range
    variety_detection_noise: list[float] = setting(factory=list, ge=0, le=10)  # [m] std of the reported positions
    # probability per frame that the camera misses a mover it sees (a lost marker); without it: 0, none missed
    variety_detection_dropout: list[float] = setting(factory=list, ge=0, le=1)

    def stage_size(self) -> float:
        """[m] side of the square room of the configured stage (crowd: `crowd_size`, else `size`)."""
        return self.crowd_size if self.stage == "crowd" else self.size


@dataclass
class NetworkConfig:
    """The fully connected Q-network: hidden layers, then one output per action."""

    hidden: list[int] = setting(factory=lambda: [64, 64], ge=1, le=65536)  # widths of the hidden layers
    dropout: float = setting(0.0, ge=0, lt=1)  # dropout probability after the hidden stack; 0 = none
    # dueling heads (Wang et al. 2016): a value and an advantage stream after the hidden stack,
    # Q = V + A - mean(A); off = the paper's single linear output (the shipped models)
    dueling: bool = False


@dataclass
class ActorConfig:
    """One actor process: a batch of arenas stepped with the shared policy."""

    num_envs: int = setting(16, ge=1, le=4096)  # arenas per actor process (vectorized)
    # steps per n-step transition; 5, not the paper's 2, because static learns much faster with it
    # (docs/experiments.md, "Learner settings on static"); the shipped models were trained with 2
    n_step: int = setting(5, ge=1, le=1000)
    chunk_size: int = setting(64, ge=1, le=4096)  # transitions per chunk sent to the replay
    epsilon_start: float = setting(1.0, ge=0, le=1)  # exploration probability at the start
    epsilon_end: float = setting(0.05, ge=0, le=1)  # and after epsilon_decay_steps
    # env steps (all actors together), linear from start to end
    epsilon_decay_steps: int = setting(100_000, ge=0, le=1e15)
    apex_epsilon: bool = False  # Ape-X per-actor epsilon apex_base^(1 + apex_alpha i / (N - 1)) instead
    apex_alpha: float = setting(7.0, ge=0, le=100)
    apex_base: float = setting(0.4, gt=0, le=1)
    ack_timeout_s: float = setting(2.0, gt=0, le=3600)  # [s] resend an unacknowledged chunk after this long
    max_unacked_chunks: int = setting(64, ge=1, le=512)  # chunks in flight, then the actor waits; <= dedup window
    torch_threads: int = setting(1, ge=1, le=1024)  # torch threads of an actor process
    # [1/s] per env: more than any machine simulates (docs/benchmarks.md: about 1,700); the learner
    # refuses actor and replay reports claiming more (learner/reports.py)
    max_env_steps_per_s: float = setting(20_000.0, gt=0, le=1e9)


@dataclass
class ReplayConfig:
    """The central replay service."""

    capacity: int = setting(1_000_000, ge=1, le=1e9)  # transitions kept; >= min_size
    min_size: int = setting(64, ge=1, le=1e9)  # transitions stored before sampling starts
    samples_per_insert: float = setting(8.0, gt=0, le=1e6)  # target ratio of sampled to inserted transitions
    samples_per_insert_tolerance: float = setting(10_000.0, ge=0, le=1e12)  # transitions of slack around that ratio
    # Hold the actors back too (Reverb's two-sided ratio, replay/limiter.py): once their inserts run more than the
    # tolerance ahead of the learner's sampling, each ack asks its actor to pause. Off = the actors never wait,
    # and on a small machine the CPU they spend on data the learner never samples is taken from the learner.
    limit_inserts: bool = False
    obs_dtype: str = setting("float32", choices=("float32", "float16"))  # storage type of observations
    storage_dir: str = ""  # folder of the memory-mapped storage; empty = <run_dir>/replay
    stats_period_s: float = setting(1.0, gt=0, le=3600)  # [s] between published stats
    obs_capacity_factor: float = setting(1.1, ge=1, le=10)  # observation slots per transition slot
    max_actors: int = setting(4096, ge=1, le=1e6)  # actor incarnations the dedup table holds (replay/dedup.py)
    fsync: bool = False  # msync data and header on every insert: survives power loss, much slower
    insert_queue: int = setting(256, ge=1, le=1e6)  # pending insert queries; when full, the actors are held back
    sample_queue: int = setting(64, ge=1, le=1e6)  # pending sample queries
    max_batches_per_request: int = setting(64, ge=1, le=10000)  # larger sample requests are refused
    # The replay's insert network (common/trust.py): with logins, the replay listens here and the actors
    # send their chunks here, one hop, instead of through the learner's router. Empty = a free loopback
    # port the learner picks for the children it starts; across machines, an address of the replay's host
    # that the actors can reach (e.g. tls/10.0.0.5:7448). Not used with zenoh.auth = false (a peer mesh,
    # where chunks take one hop anyway).
    insert_endpoint: str = ""
    # Prioritized replay, proportional (Schaul et al. 2016), Ape-X style (Horgan et al. 2018): a transition
    # is drawn with probability p_i^alpha / sum_j p_j^alpha, p = |TD error| + priority_eps; the actors send
    # the initial |TD| of each transition (their own network), the learner sends the new one after each
    # update, and the loss is weighted by (N P(i))^-beta / max (beta from priority_beta_start to 1 over
    # priority_beta_steps sampled transitions). Off = uniform sampling, the actors compute no |TD|.
    prioritized: bool = False
    priority_alpha: float = setting(0.6, ge=0, le=1)  # how much priorities count; 0 = uniform (the paper's 0.6)
    priority_beta_start: float = setting(0.4, ge=0, le=1)  # importance-sampling exponent at the start (0.4)
    # sampled transitions (the replay's `sampled` counter, batch_size per learner update) over which beta
    # rises linearly to 1: 5M = about 80k updates of 64, a few minutes of training on the 2-core machine
    priority_beta_steps: int = setting(5_000_000, ge=1, le=1e15)
    priority_eps: float = setting(1e-3, gt=0, le=1e3)  # added to |TD|: a transition of TD error 0 can still be drawn


@dataclass
class LearnerConfig:
    """The DQN learner, its stopping rule and the run around it."""

    discount: float = setting(0.99, ge=0, le=1)  # gamma, per env step
    learning_rate: float = setting(2.5e-4, gt=0, le=1)  # Adam step size
    batch_size: int = setting(64, ge=1, le=65536)  # transitions per update
    target_sync_steps: int = setting(2000, ge=1, le=1e9)  # updates between target-network syncs
    double_dqn: bool = True  # double DQN targets (the online network picks the next action)
    loss: str = setting("mse", choices=("mse", "huber"))  # TD loss
    grad_clip: float = setting(10.0, ge=0, le=1e6)  # largest gradient norm; 0 = no clipping
    average_tau: float = setting(0.0, ge=0, le=1)  # Polyak weight of the evaluated and shipped average; 0 = off
    weights_every: int = setting(50, ge=1, le=1e9)  # updates between weight broadcasts
    # [1/s] more updates than any learner makes (docs/benchmarks.md: 340-870 on CPU); actors refuse weights
    # versions that advance faster than this / weights_every (actors/weights.py)
    max_updates_per_s: float = setting(10_000.0, gt=0, le=1e9)
    prefetch_batches: int = setting(16, ge=1, le=4096)  # batches kept ready ahead of the learner
    batches_per_request: int = setting(4, ge=1, le=1024)  # batches fetched per replay query
    # Stopping: training success over the last success_window episodes >= success_bound, and the greedy
    # gate (schedule section)
    success_bound: float = setting(0.95, ge=0, le=1)  # mean training success that stops the run
    # the same for a run on variety (arena.variety_*, learner/schedule.py): its training episodes are harder
    # than the stage, so a lower bound asks the gate, which judges the stage itself
    variety_success_bound: float = setting(0.85, ge=0, le=1)
    success_window: int = setting(100, ge=1, le=1e6)  # training episodes in the success mean
    max_env_steps: int = setting(0, ge=0, le=1e15)  # stop after this many env steps; 0 = no limit
    max_minutes: float = setting(0.0, ge=0, le=1e7)  # [min] stop after this long; 0 = no limit
    checkpoint_every_s: float = setting(60.0, gt=0, le=86400)  # [s] between checkpoints
    device: str = "cpu"  # torch device of the learner
    seed: int = setting(0, ge=0, le=2**62)  # root seed of the run
    actors_per_core: int = setting(1, ge=1, le=64)  # actor processes per CPU core, when num_actors is 0
    num_actors: int = setting(0, ge=0, le=4096)  # actor processes; 0 = actors_per_core x CPU cores
    run_dir: str = ""  # folder of the run; empty = runs/<stage>-<timestamp>
    init_model: str = ""  # model file to start the network from (same layout); empty = random weights
    actor_niceness: int = setting(10, ge=0, le=19)  # nice level of the actors above the learner's
    # where the greedy evaluations are played (learner/evaluator.py): "inline" on the learner's thread,
    # which waits for them; "process" in a child process while the learner trains on, for a machine with
    # a core to spare (why not by default: docs/experiments.md, "The evaluator")
    evaluator: str = setting("inline", choices=("inline", "process"))
    # nice level of the evaluator's process above the learner's: the actors' by default, so that an
    # evaluation takes the actors' share of the CPU, not the learner's
    evaluator_niceness: int = setting(10, ge=0, le=19)
    # the run stops with an error when a child (replay, actor) exits this often in a row, each time
    # within a minute of its start (learner/supervisor.py)
    max_child_failures: int = setting(5, ge=1, le=1000)
    curriculum: bool = False  # static -> dynamic -> semantic, semantic layout throughout (--stage curriculum)


@dataclass
class ScheduleConfig:
    """The run's schedule beyond the paper's stopping rule (learner/schedule.py, learner/selection.py):
    the greedy gate every phase must pass, the semantic safety phase, and the choice of the shipped
    weights in it. Experiment knobs, not in the paper; docs/experiments.md has how they were set."""

    # The greedy gate, besides the training bound (learner.success_bound): greedy (epsilon 0) success on
    # greedy_episodes seeded episodes >= the stage's bound, then (gate_rule "confirmed") the same weights
    # again on greedy_confirm_episodes fresh ones, or ("consecutive") in greedy_passes checks in a row
    greedy_bound_static: float = setting(0.96, ge=0, le=1)  # greedy success the gate needs on `static`; 0 = no gate
    greedy_bound_dynamic: float = setting(0.92, ge=0, le=1)  # the same on `dynamic`
    greedy_bound_semantic: float = setting(0.92, ge=0, le=1)  # the same on `semantic`
    # the same on `crowd`: lower, since people at walking speed can catch the 0.22 m/s robot (not yet measured)
    greedy_bound_crowd: float = setting(0.8, ge=0, le=1)
    greedy_episodes: int = setting(200, ge=1, le=1e6)  # seeded episodes per greedy check
    greedy_every_s: float = setting(60.0, ge=0, le=86400)  # [s] between greedy checks for the learning curve; 0 = off
    # "confirmed": the first weights whose check and confirmation both reach the bound end the phase and
    # are shipped; "consecutive": the rule the shipped models were trained with (a failed check restarts
    # the count; the last weights are shipped). learner/schedule.py says why
    gate_rule: str = setting("confirmed", choices=("confirmed", "consecutive"))
    # greedy episodes on fresh seeds that confirm a passing check ("confirmed"): an unbiased second look
    # at the same weights, since the check that passed was picked among many for its luck
    greedy_confirm_episodes: int = setting(400, ge=1, le=1e6)
    # "consecutive": gate checks in a row (each on newer weights) that must pass
    greedy_passes: int = setting(2, ge=1, le=1000)
    greedy_recheck_s: float = setting(20.0, ge=0, le=86400)  # [s] at least this long between gate checks
    greedy_seed: int = setting(1_000_003, ge=0, le=2**62)  # seed of the greedy episodes (apart from the actors')
    # The safety phase: a run whose last stage is `semantic` trains this many more env steps after it
    # first meets its bounds, with the two penalties below, then stops at the next time they are met
    safety_env_steps: int = setting(8_000_000, ge=0, le=1e15)  # env steps of the safety phase; 0 = no phase
    safety_human_violation: float = setting(-40.0, ge=-1e6, le=0)  # rewards.human_violation during the safety phase
    safety_human_linger: float = setting(-2.0, ge=-1e6, le=0)  # rewards.human_linger during the safety phase
    # Weight selection in the safety phase: a screen of safety_select_episodes greedy episodes this often,
    # confirmed on safety_confirm_episodes more; the version with the fewest human-zone steps that
    # reaches greedy_bound_semantic is shipped
    # [s] learner time between screens; 0 = ship the last weights
    safety_select_every_s: float = setting(30.0, ge=0, le=86400)
    safety_select_episodes: int = setting(500, ge=1, le=1e6)  # greedy semantic episodes per screen
    safety_confirm_episodes: int = setting(1500, ge=0, le=1e7)  # more episodes to confirm a better screen

    def greedy_bound(self, stage: str) -> float:
        """The greedy gate's success bound on `stage`."""
        return getattr(self, f"greedy_bound_{stage}")

    def safety_rewards(self) -> dict[str, float]:
        """The reward values the safety phase plays with instead of the config's (`RewardConfig` fields)."""
        return {"human_violation": self.safety_human_violation, "human_linger": self.safety_human_linger}


@dataclass
class ZenohConfig:
    """Zenoh sessions. The embedded default is peer mode on loopback, multicast scouting off."""

    mode: str = setting("peer", choices=("peer", "client", "router"))  # client: connect to a router
    listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:0"])  # endpoints to listen on
    connect: list[str] = field(default_factory=list)  # endpoints to connect to
    namespace: str = "arenaz"  # every key lives under <namespace>/<run_id>/...
    run_id: str = ""  # empty = generated by the learner
    # TLS for multi-machine runs (endpoints then use tls/host:port); file paths, empty = none
    tls_root_ca: str = ""
    tls_certificate: str = ""
    tls_private_key: str = ""
    tls_verify_name: bool = True  # check the peer's certificate name against its address
    tls_mutual: bool = True  # peers must present a certificate signed by tls_root_ca
    shared_memory: bool = True  # zenoh shared memory between processes of one machine
    listen_beyond_loopback: bool = False  # allow listening on a non-loopback address
    link_lease_ms: int = setting(3000, ge=1, le=600_000)  # [ms] a silent peer is declared dead after this long
    # A training run's network (common/trust.py): the learner is a router that checks every login and
    # applies the role table; the replay, actors and tools are clients logging in with their role.
    auth: bool = True  # false = no logins, no access control: anyone who reaches the endpoint joins
    credentials: str = ""  # the run's credentials file; empty = <run_dir>/credentials.json, made by the learner
    connect_timeout_s: float = setting(30.0, ge=0, le=3600)  # [s] how long a run client tries to reach the router
    # Deployment (a robot's zenoh-bridge-ros2dds, the bridge): used only when set
    username: str = ""  # user name to log in with (zenoh usrpwd), with password_file
    password_file: str = ""  # file holding the password of `username` (one line)
    auth_dictionary: str = ""  # a listening session requires logins from this dictionary file (user:password lines)


@dataclass
class BridgeConfig:
    """The hardware-less Turtlebot3 bridge."""

    # The two ways a robot's topics get a prefix (docs/deploy.md, "Namespaces"): the ROS node namespace
    # of its bring-up (relative names under it: tb3_0/scan; absolute /clock, /tf stay clock, tf) and
    # zenoh-bridge-ros2dds's own `namespace` option (every key prefixed, absolute ones included: tb3_0/tf)
    robot_namespace: str = ""  # ROS node namespace, e.g. tb3_0: keys tb3_0/scan, tb3_0/cmd_vel; clock, tf
    ros2dds_namespace: str = ""  # zenoh-bridge-ros2dds's `namespace`, e.g. tb3_0: keys tb3_0/scan, tb3_0/tf, ...
    # Where the bridge listens and the agent and planners connect when no endpoint is configured
    endpoint: str = "tcp/127.0.0.1:7447"
    scan_rate_hz: float = setting(5.0, gt=0, le=1000)  # [Hz] laser scans per simulated second
    odom_rate_hz: float = setting(20.0, gt=0, le=1000)  # [Hz] odometry messages per simulated second
    # The drive as the Burger's software leaves a command (common/robot.py: turtlebot3_node, then the
    # OpenCR firmware; docs/deploy.md "Drive your own Turtlebot3" has the effective limits):
    # cmd_vel is truncated towards zero to command_resolution, constrained to the max_* velocities,
    # turned into wheel rim speeds, each clipped to max_wheel_velocity and truncated to
    # wheel_velocity_resolution. 0 for a resolution = exact (a base without the rounding).
    command_resolution: float = setting(1 / CMD_VEL_SCALE, ge=0, le=1)  # [m/s, rad/s] turtlebot3_node's int32(x * 100)
    max_linear_velocity: float = setting(FIRMWARE_MAX_LINEAR_VELOCITY, gt=0, le=10)  # [m/s] firmware constrain
    max_angular_velocity: float = setting(FIRMWARE_MAX_ANGULAR_VELOCITY, gt=0, le=100)  # [rad/s] firmware constrain
    max_wheel_velocity: float = setting(MAX_WHEEL_UNITS / DXL_UNITS_PER_MPS, gt=0, le=10)  # [m/s] per wheel rim
    wheel_velocity_resolution: float = setting(1 / DXL_UNITS_PER_MPS, ge=0, le=1)  # [m/s] one Dynamixel unit at the rim
    wheel_separation: float = setting(WHEEL_SEPARATION, gt=0, le=2)  # [m] Burger, turtlebot3_bringup burger.yaml
    # Not the firmware's (it sets no acceleration profile: motors.profile_acceleration 0.0), the motors'
    # response to a step in the wheel velocities, as the planners assume it
    max_linear_acceleration: float = setting(2.5, gt=0, le=100)  # [m/s^2]
    max_angular_acceleration: float = setting(3.2, gt=0, le=100)  # [rad/s^2]
    # [s] the simulated robot stops when no command came for this long; 0 = never, as a Jazzy Burger:
    # turtlebot3_node and its firmware keep the last cmd_vel while the node runs (the firmware's 500 ms
    # timeout watches turtlebot3_node's heartbeat only, ROBOTIS-GIT/turtlebot3#1154; the ROS 1
    # firmware stopped after CONTROL_MOTOR_TIMEOUT, 500 ms without cmd_vel)
    watchdog_s: float = setting(0.5, ge=0, le=60)
    # The watchdog's stop is the base's full braking, not the planners' acceleration limits: a Burger's
    # firmware zeroes the wheel velocities with no acceleration profile (turtlebot3_bringup burger.yaml:
    # motors.profile_acceleration 0.0, infinite in the XL430's control table), so the wheels brake as
    # hard as torque and grip allow. 2.5 m/s^2 at the wheel rims is the braking the Burger's own nav2
    # configuration declares (turtlebot3_navigation2 burger.yaml: decel_lim_x -2.5), a lower bound of
    # the real braking; the faster wheel decelerates at it and the robot stops along its arc.
    brake_deceleration: float = setting(2.5, gt=0, le=100)  # [m/s^2] of the faster wheel's rim while braking
    odom_drift_linear: float = setting(0.01, ge=0, le=1)  # relative std of the odometry's distance error
    odom_drift_angular: float = setting(0.02, ge=0, le=1)  # relative std of the odometry's heading error
    marker_noise: float = setting(0.02, ge=0, le=10)  # [m] std of the camera's goal-position estimate
    marker_dropout: float = setting(0.1, ge=0, le=1)  # probability a marker detection is missed
    camera_rate_hz: float = setting(10.0, gt=0, le=1000)  # [Hz] camera detections per simulated second
    time_factor: float = setting(1.0, ge=0, le=1000)  # simulated seconds per wall second; 0 = as fast as possible
    # Simulated time only: at each control instant (every arena.dt) the clock waits for the follower's
    # command for it (deploy/bridge/lockstep.py, as Gazebo's lockstep), so a follower never falls behind
    lockstep: bool = False
    # [s] of wall time the lock-stepped clock waits for a command before stepping on (counted): a
    # follower that never answers (none yet, or a real ROS node, which attaches no control instant)
    # slows the clock to one control period per timeout instead of stopping it; 10 s: a planner's first
    # step (numba's and torch's first calls) took over 2 s on the loaded development machine
    lockstep_timeout_s: float = setting(10.0, gt=0, le=60)
    # What sim/reset and sim/snapshot accept (deploy/bridge/requests.py); more is refused with a reason
    max_request_bytes: int = setting(262_144, gt=0, le=1 << 26)  # a request payload (a 64-obstacle scenario is ~20 kB)
    max_scenario_size: float = setting(20.0, gt=0, le=1000)  # [m] side of a requested arena
    max_scenario_things: int = setting(256, ge=0, le=100_000)  # obstacles plus movers in a requested scenario
    max_polygon_vertices: int = setting(64, ge=3, le=10_000)  # vertices of one requested polygon obstacle
    max_mover_speed: float = setting(2.0, ge=0, le=100)  # [m/s] a requested mover's speed


@dataclass
class RosConfig:
    """How the deploy processes (bridge, agent, planners) speak ROS 2 (docs/deploy.md)."""

    # Time as ROS 2 nodes keep it: false = the wall clock (a real robot publishes no /clock); true =
    # follow the simulated clock on /clock, as a node with use_sim_time does
    use_sim_time: bool = False
    # The ROS type of the velocity commands the agent and the planners send on cmd_vel: "auto" = the type
    # the robot side announces for its cmd_vel subscriber (zenoh-bridge-ros2dds's liveliness token),
    # TwistStamped (Jazzy's bring-up default) when none is announced; or that type, whatever is announced
    cmd_vel_type: str = setting("auto", choices=("auto", "Twist", "TwistStamped"))
    # [s] how long to wait for the robot side's cmd_vel token at start (with cmd_vel_type "auto")
    cmd_vel_discovery_s: float = setting(3.0, gt=0, le=60)


@dataclass
class DwaConfig:
    """Dynamic Window Approach (Fox, Burgard, Thrun 1997), with the agent's velocity limits, rate and
    time-out (action table |v| <= 0.15 m/s, |w| <= 1.5 rad/s, 10 Hz), so the comparison is fair."""

    max_linear_velocity: float = setting(0.15, gt=0, le=MAX_LINEAR_VELOCITY)  # [m/s]
    # [m/s] negative = backwards; <= max_linear_velocity
    min_linear_velocity: float = setting(-0.15, ge=-MAX_LINEAR_VELOCITY, le=MAX_LINEAR_VELOCITY)
    max_angular_velocity: float = setting(1.5, gt=0, le=MAX_ANGULAR_VELOCITY)  # [rad/s]
    linear_acceleration: float = setting(2.5, gt=0, le=100)  # [m/s^2] also the braking deceleration
    angular_acceleration: float = setting(3.2, gt=0, le=100)  # [rad/s^2] also the angular braking
    control_rate_hz: float = setting(10.0, gt=0, le=1000)  # [Hz] the window spans one period
    linear_samples: int = setting(21, ge=1, le=1001)  # sampled linear velocities (odd: v = 0 is sampled)
    angular_samples: int = setting(41, ge=1, le=1001)  # sampled angular velocities (odd: w = 0 is sampled)
    sim_time: float = setting(1.5, gt=0, le=60)  # [s] rollout horizon
    sim_dt: float = setting(0.1, gt=0, le=10)  # [s] rollout step
    heading_weight: float = setting(0.8, ge=0, le=1000)  # Fox's alpha: heading to the goal at the predicted pose
    # Fox's beta: clearance along the arc, capped at clearance_cap
    clearance_weight: float = setting(0.2, ge=0, le=1000)
    velocity_weight: float = setting(0.2, ge=0, le=1000)  # Fox's gamma: forward speed / max speed
    progress_weight: float = setting(1.0, ge=0, le=1000)  # goal-distance reduction over the horizon
    clearance_cap: float = setting(0.5, gt=0, le=100)  # [m] clearance at or above this scores 1
    safety_margin: float = setting(0.03, ge=0, le=1)  # [m] added to the robot radius for collision checks
    goal_tolerance: float = setting(0.05, ge=0, le=10)  # [m] stop when the goal is this close


@dataclass
class NavConfig:
    """The traditional stack: global planner on the static map + DWA."""

    grid_resolution: float = setting(0.05, gt=0, le=10)  # [m] cell size of the pre-built map
    inflation: float = setting(0.05, ge=0, le=10)  # [m] band beyond the robot radius where cells cost more
    inflation_cost: float = setting(5.0, ge=0, le=1000)  # extra cost factor at the inscribed radius, falling to 0
    replan_period_s: float = setting(1.0, gt=0, le=3600)  # [s] between global replans
    lookahead: float = setting(0.4, gt=0, le=100)  # [m] local goal distance along the path
    blocked_distance: float = setting(0.6, ge=0, le=100)  # [m] laser points on the path this close ahead block it
    laser_obstacle_radius: float = setting(0.05, ge=0, le=10)  # [m] radius marked around a laser hit on replans


@dataclass
class EvaluationConfig:
    """The evaluation protocol."""

    time_limit_s: float = setting(60.0, gt=0, le=86400)  # [s] simulated time per run, the same for every planner
    num_goals: int = setting(10, ge=1, le=10000)  # paper protocol: goals at distances spaced evenly in [min, max]
    runs_per_goal: int = setting(3, ge=1, le=10000)  # paper protocol: runs per goal (movers re-seeded per run)
    goal_distance_min: float = setting(0.2, ge=0, le=150)  # [m]
    goal_distance_max: float = setting(2.5, gt=0, le=150)  # [m] >= goal_distance_min
    # [m] the paper protocol's fixed start, inside the arena (centred at the origin)
    start_x: float = setting(-1.5, gt=-50, lt=50)
    start_y: float = setting(-1.5, gt=-50, lt=50)  # [m]
    start_theta: float = setting(0.785, ge=-math.pi, le=math.pi)  # [rad] start heading
    seeded_scenarios: int = setting(100, ge=1, le=1e6)  # seeded protocol: scenarios per stage or family
    seed: int = setting(0, ge=0, le=2**62)  # protocol seed: every scenario (layout, goals, mover seeds) derives from it
    # Bridge mode's clock (docs/benchmarks.md "Evaluation speed" has the measurements). Lock-step: the
    # bridge steps on from each control instant once the planner's command for it has come
    # (deploy/bridge/lockstep.py): no planner can fall behind, whatever the load; paced at time_factor
    # alone, a loaded machine leaves dwa and nav behind even at 4 (hundreds of late commands)
    lockstep: bool = True
    # simulated seconds per wall second of the bridge, at most; 0 = as fast as the planners answer
    # (lock-step only: unpaced and not lock-stepped, every planner would fall behind)
    time_factor: float = setting(0.0, ge=0, le=1000)
    # bridge mode: bridge+planner pairs running at once, the cases split among them; one per core of
    # the development machine (2): a lock-stepped pair keeps about one core busy (its planner ~80 %)
    workers: int = setting(2, ge=1, le=64)
    out_dir: str = ""  # output folder; empty = runs/eval-<timestamp>
    # The seeded protocol's scenario families (`--family`, common/arena/families.py, docs/worlds.md): their
    # geometry. Social-force people walk at arena.human_speed_min..max (0.5-1.0 m/s) with arena's behaviour
    # mix; the defaults leave the robot (0.22 m/s) a path it drives within time_limit_s in most runs. The
    # largest worlds are 20 m across, the bridge's default bridge.max_scenario_size.
    # circle crossing: robot and people start on this circle, each heads for the opposite point (6 m across)
    family_circle_radius: float = setting(3.0, ge=1, le=9)  # [m]
    family_circle_humans: int = setting(5, ge=0, le=50)
    # square crossing: people walk between the square's left and right quarters, across the robot's path
    family_square_width: float = setting(6.0, ge=2, le=19)  # [m]
    family_square_humans: int = setting(5, ge=0, le=50)
    # corridor head-on and overtaking: a closed corridor the robot drives along from end to end
    family_corridor_length: float = setting(8.0, ge=3, le=20)  # [m]
    family_corridor_width: float = setting(2.0, ge=0.8, le=10)  # [m] room for a person and the robot side by side
    family_head_on_humans: int = setting(2, ge=0, le=20)  # walking towards the robot
    family_overtaking_humans: int = setting(2, ge=0, le=20)  # walking ahead of it, its way, slower
    # [m/s] overtaking: below the robot's 0.22 m/s, so the robot catches up with them and must pass
    family_overtaking_speed: float = setting(0.1, ge=0, le=0.2)
    # doorway: a square room halved by a wall with a door; people come through it towards the robot
    family_doorway_size: float = setting(6.0, ge=3, le=20)  # [m]
    family_door_width: float = setting(1.2, ge=0.5, le=5)  # [m] a double door: a person and the robot pass at once
    family_doorway_humans: int = setting(3, ge=0, le=20)
    # crowd: people walking to random places in an open square room at this density (CrowdNav-style)
    family_crowd_size: float = setting(6.0, ge=3, le=20)  # [m]
    family_crowd_density: float = setting(0.15, ge=0, le=0.5)  # [people / m^2] of the room's floor


@dataclass
class ViewConfig:
    """Rerun live view."""

    max_rate_hz: float = setting(5.0, ge=0, le=1000)  # [Hz] arena frames per wall second (the rest skipped); 0 = all
    web_port: int = setting(9090, ge=1, le=65535)  # HTTP port of the web viewer (--web), on 127.0.0.1
    dashboard_rate_hz: float = setting(2.0, ge=0, le=1000)  # [Hz] training dashboard points per wall second; 0 = all


@dataclass
class Config:
    arena: ArenaConfig = field(default_factory=ArenaConfig)
    rewards: RewardConfig = field(default_factory=RewardConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    actor: ActorConfig = field(default_factory=ActorConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    bridge: BridgeConfig = field(default_factory=BridgeConfig)
    ros: RosConfig = field(default_factory=RosConfig)
    dwa: DwaConfig = field(default_factory=DwaConfig)
    nav: NavConfig = field(default_factory=NavConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    view: ViewConfig = field(default_factory=ViewConfig)

    # ---- loading and saving -------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Config:
        return _from_dict(cls, _moved_to_new_places(data), "")

    @classmethod
    def from_stored(cls, data: dict[str, Any]) -> tuple[Config, list[str]]:
        """The config stored with a model by an earlier version: keys this version no longer has are
        dropped (their names returned, for a warning) rather than refused; values are still checked."""
        dropped: list[str] = []
        return _from_dict(cls, _moved_to_new_places(data), "", dropped), dropped

    @classmethod
    def from_toml(cls, path: str | Path) -> Config:
        try:
            with open(path, "rb") as f:
                data = tomllib.load(f)
        except FileNotFoundError:
            raise ConfigError(f"config file {path} does not exist") from None
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"config file {path} is not valid TOML: {e}") from None
        return cls.from_dict(data)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_toml(self) -> str:
        return dump_toml(self.to_dict())

    def validate(self) -> Config:
        """Check every value against what its field allows, and the values that bound each other;
        raise ConfigError naming the field and what is allowed. Returns the config itself."""
        for section in dataclasses.fields(self):
            part = getattr(self, section.name)
            for f in dataclasses.fields(part):
                value = getattr(part, f.name)
                if f.metadata or (isinstance(value, (int, float)) and not isinstance(value, bool)):
                    _check_value(f"{section.name}.{f.name}", value, f.metadata)
        _check_relations(self)
        return self


class ConfigError(ValueError):
    """A configuration value that cannot be used; the message says which and why."""


_BOUNDS = {"gt": (">", operator.gt), "ge": (">=", operator.ge), "lt": ("<", operator.lt), "le": ("<=", operator.le)}


def _check_value(name: str, value: Any, allowed: typing.Mapping[str, Any]) -> None:
    """Raise ConfigError unless `value` (every element of a list) is within `allowed` (see `setting`)."""
    for v in value if isinstance(value, list) else [value]:
        if "choices" in allowed:
            if v not in allowed["choices"]:
                raise ConfigError(f"{name} = {v!r} is not allowed; allowed: {', '.join(map(str, allowed['choices']))}")
            continue
        bounds = {key: allowed[key] for key in _BOUNDS if key in allowed}
        number = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        if not number or not all(_BOUNDS[key][1](v, bound) for key, bound in bounds.items()):
            wanted = " and ".join(f"{_BOUNDS[key][0]} {_number(bound)}" for key, bound in bounds.items())
            finite = "" if number else "a finite number"
            raise ConfigError(f"{name} must be {' '.join(filter(None, (finite, wanted)))}, got {v!r}")


def _number(bound: float) -> str:
    """A bound as the error message shows it: an integer in full, a float in its short form."""
    return str(bound) if isinstance(bound, int) else f"{bound:g}"


def _check_relations(config: Config) -> None:
    """The values that bound each other: least <= largest, and the evaluation's start inside the arena."""
    pairs = (("arena.goal_distance_min", "arena.goal_distance_max"),
             ("arena.obstacle_size_min", "arena.obstacle_size_max"),
             ("arena.human_speed_min", "arena.human_speed_max"),
             ("evaluation.goal_distance_min", "evaluation.goal_distance_max"),
             ("dwa.min_linear_velocity", "dwa.max_linear_velocity"),
             ("replay.min_size", "replay.capacity"))
    for low, high in pairs:
        if _get(config, low) > _get(config, high):
            raise ConfigError(f"{low} must be <= {high}, got {_get(config, low)} > {_get(config, high)}")
    if not config.arena.range_min < config.arena.range_max:
        raise ConfigError(f"arena.range_min must be < arena.range_max, got {config.arena.range_min} "
                          f">= {config.arena.range_max}")
    if not abs(config.arena.laser_offset_x) < config.arena.robot_radius:
        raise ConfigError(f"arena.laser_offset_x must put the laser on the robot, within "
                          f"+-{config.arena.robot_radius:g} m (arena.robot_radius), got {config.arena.laser_offset_x}")
    _check_world(config.arena)
    _check_variety(config)
    if len(config.arena.human_behaviours) != len(BEHAVIOURS) or not sum(config.arena.human_behaviours) > 0:
        raise ConfigError(f"arena.human_behaviours must be {len(BEHAVIOURS)} shares of {', '.join(BEHAVIOURS)}, "
                          f"not all 0, got {config.arena.human_behaviours}")
    half = config.arena.size / 2
    for name in ("evaluation.start_x", "evaluation.start_y"):
        if not abs(_get(config, name)) < half:
            raise ConfigError(f"{name} must be inside the arena, within +-{half:g} m "
                              f"(arena.size / 2), got {_get(config, name)}")


VARIETY_RANGES = ("variety_size", "variety_num_static_obstacles", "variety_num_humans", "variety_human_speed_scale",
                  "variety_unusual_behaviour",
                  "variety_detection_fov_deg", "variety_detection_range", "variety_detection_noise",
                  "variety_detection_dropout")  # the [lo, hi] ones; variety_noise is a list of levels


def _check_variety(config: Config) -> None:
    """Every variety range is empty or [lo, hi] with lo <= hi (the bounds are its field's), the fastest scaled
    human within the speeds' bound, and every world drawn fits the smallest room drawn (the evaluation's
    start is not checked against it: deploy.evaluate builds its scenarios in the base room)."""
    arena = config.arena
    for name in VARIETY_RANGES:
        bounds = getattr(arena, name)
        if bounds and not (len(bounds) == 2 and bounds[0] <= bounds[1]):
            raise ConfigError(f"arena.{name} must be [] (off) or [lo, hi] with lo <= hi, got {bounds}")
    if arena.variety_human_speed_scale:
        fastest = arena.variety_human_speed_scale[1] * max(arena.human_speed, arena.human_speed_max)
        if not fastest <= 10:
            raise ConfigError(f"arena.variety_human_speed_scale must keep every human speed <= 10 m/s, got "
                              f"{arena.variety_human_speed_scale} x {max(arena.human_speed, arena.human_speed_max):g}")
    which = "crowd_size" if arena.stage == "crowd" else "size"
    smallest = arena.variety_size[0] if arena.variety_size else arena.stage_size()
    for world in arena.variety_world or [arena.world]:
        try:
            _check_world(dataclasses.replace(arena, world=world, **{which: smallest}))
        except ConfigError as e:
            raise ConfigError(f"arena.variety_size's smallest room ({smallest:g} m) or arena.variety_world "
                              f"{arena.variety_world} does not hold the world {world!r}: {e}") from None


def _check_world(arena: ArenaConfig) -> None:
    """The settings of `arena.world` fit each other: a map path exactly with world "map", a map that lies
    inside the square, a corridor no wider than it, doors that fit the narrowest wall of a rooms plan."""
    if (arena.world == "map") != bool(arena.map_path):
        raise ConfigError(f"arena.map_path must be set exactly when arena.world = 'map', got world "
                          f"{arena.world!r} and map_path {arena.map_path!r}")
    if arena.world == "corridor" and not arena.corridor_width <= arena.stage_size():
        raise ConfigError(f"arena.corridor_width must be <= the stage's room ({arena.stage_size():g} m), "
                          f"got {arena.corridor_width}")
    if arena.world == "rooms":
        from common.arena.floorplans import widest_door

        widest = widest_door(arena.stage_size(), arena.rooms_per_side)
        if not arena.door_width <= widest:
            raise ConfigError(f"arena.door_width must be <= {widest:.3g} m for {arena.rooms_per_side} rooms per "
                              f"side of the stage's room ({arena.stage_size():g} m), got {arena.door_width}")
    if arena.world == "map":
        from common.arena.maps import MapError, load_map

        try:
            bounds = load_map(arena.map_path).bounds
        except MapError as e:
            raise ConfigError(f"arena.map_path: {e}") from None
        needed = 2 * max(abs(b) for b in bounds)
        if not needed <= arena.stage_size():
            which = "arena.crowd_size" if arena.stage == "crowd" else "arena.size"
            raise ConfigError(f"{which} must be >= {needed:g} to hold the map {arena.map_path} (it spans x "
                              f"{bounds[0]:g}..{bounds[2]:g}, y {bounds[1]:g}..{bounds[3]:g} m), "
                              f"got {arena.stage_size():g}")


def _get(config: Config, name: str) -> Any:
    section, key = name.split(".")
    return getattr(getattr(config, section), key)


# Keys an earlier version kept in another section: old dotted name -> its place now. Configs written
# then (run folders' config.toml, models' stored configs) and `--set` with the old name still work.
MOVED = {
    **{f"learner.{name}": f"schedule.{name}" for name in (
        "greedy_bound_static", "greedy_bound_dynamic", "greedy_bound_semantic", "greedy_episodes", "greedy_every_s",
        "greedy_passes", "greedy_recheck_s", "greedy_seed", "safety_env_steps", "safety_select_every_s",
        "safety_select_episodes", "safety_confirm_episodes")},
    "rewards.safety_human_violation": "schedule.safety_human_violation",
    "rewards.safety_human_linger": "schedule.safety_human_linger",
    "bridge.cmd_vel_type": "ros.cmd_vel_type",
}


def _moved_to_new_places(data: Any) -> Any:
    """A copy of `data` (a nested config dict) with every key of `MOVED` at its new place; a value
    already at the new place wins."""
    if not isinstance(data, dict):
        return data  # _from_dict says what is wrong with it
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    for old, new in MOVED.items():
        (old_section, old_name), (new_section, new_name) = old.split("."), new.split(".")
        section = data.get(old_section)
        if isinstance(section, dict) and old_name in section:
            value = section.pop(old_name)
            target = data.setdefault(new_section, {})
            if isinstance(target, dict):
                target.setdefault(new_name, value)
    return data


def _from_dict(cls: type, data: dict[str, Any], prefix: str, dropped: list[str] | None = None):
    """Build `cls` from a nested dict; unknown keys are refused, or (with a `dropped` list) skipped
    and their dotted names appended to it."""
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix or 'config'} must be a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown and dropped is not None:
        dropped.extend(sorted(prefix + k for k in unknown))
    elif unknown:
        raise ConfigError(
            f"unknown key(s) {', '.join(sorted(prefix + k for k in unknown))}; "
            f"allowed in {prefix.rstrip('.') or 'config'}: {', '.join(sorted(names))}"
        )
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        hint = hints[f.name]
        value = data[f.name]
        if dataclasses.is_dataclass(hint):
            kwargs[f.name] = _from_dict(hint, value, f"{prefix}{f.name}.", dropped)
        else:
            kwargs[f.name] = _coerce(value, hint, f"{prefix}{f.name}")
    return cls(**kwargs)


def _coerce(value: Any, hint: Any, name: str) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        if value is None and type(None) in args:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, name)
            except ConfigError:
                pass
        raise ConfigError(f"{name}: {value!r} does not fit {hint}")
    if origin is list:
        if isinstance(value, str):
            value = [v for v in value.split(",") if v]
        if not isinstance(value, list):
            raise ConfigError(f"{name} must be a list, got {value!r}")
        return [_coerce(v, args[0], name) for v in value]
    if hint is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "1", "yes", "on", "false", "0", "no", "off"):
            return value.lower() in ("true", "1", "yes", "on")
        raise ConfigError(f"{name} must be true or false, got {value!r}")
    if hint is int:
        if isinstance(value, bool):
            raise ConfigError(f"{name} must be an integer, got {value!r}")
        if isinstance(value, int):
            return value
        if isinstance(value, str):
            try:
                return int(value.replace("_", ""))
            except ValueError:
                pass
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise ConfigError(f"{name} must be an integer, got {value!r}")
    if hint is float:
        if isinstance(value, bool):
            raise ConfigError(f"{name} must be a number, got {value!r}")
        try:
            return float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{name} must be a number, got {value!r}") from None
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{name} must be a string, got {value!r}")
        return value
    return value


def apply_overrides(config: Config, overrides: list[str]) -> Config:
    """Apply `section.field=value` strings (from `--set`) and return the new config."""
    data = config.to_dict()
    for item in overrides:
        key, sep, raw = item.partition("=")
        parts = MOVED.get(key.strip(), key.strip()).split(".")
        if not sep or len(parts) != 2:
            raise ConfigError(f"--set takes section.field=value, got {item!r}")
        section, name = parts
        if section not in data or not isinstance(data[section], dict):
            raise ConfigError(f"unknown config section {section!r}; allowed: {', '.join(data)}")
        if name not in data[section]:
            raise ConfigError(
                f"unknown key {section}.{name}; allowed: {', '.join(sorted(data[section]))}"
            )
        raw = raw.strip()
        if raw.lower() in ("none", "null") and data[section][name] is None:
            value: Any = None
        else:
            try:
                value = tomllib.loads(f"v = {raw}")["v"]
            except tomllib.TOMLDecodeError:
                value = raw  # bare strings need no quotes on the command line
        data[section][name] = value
    return Config.from_dict(data)


def with_robot_endpoint(config: Config, *, listen: bool) -> Config:
    """The bridge (listen=True) or a process driving it (listen=False) on `bridge.endpoint`, unless
    endpoints were configured: the default peer listens on a random loopback port and connects nowhere."""
    z = config.zenoh
    if listen and z.listen == ZenohConfig().listen:
        z.listen = [config.bridge.endpoint]
    if not listen and not z.connect:
        z.connect = [config.bridge.endpoint]
    return config


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> Config:
    """Defaults, then the TOML file (if any), then `--set` overrides; validated."""
    config = Config.from_toml(path) if path else Config()
    if overrides:
        config = apply_overrides(config, overrides)
    return config.validate()


def dump_toml(data: dict[str, Any]) -> str:
    """A minimal TOML writer for the nested dict of a Config (tables of scalars and lists)."""
    lines: list[str] = []
    for section, values in data.items():
        lines.append(f"[{section}]")
        for key, value in values.items():
            if value is None:
                lines.append(f"# {key} = (unset)")
                continue
            lines.append(f"{key} = {_toml_value(value)}")
        lines.append("")
    return "\n".join(lines)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")
