"""The one configuration object of arenaz.

Every default of every process lives here, as a field of a small dataclass with a docstring-like
comment; the paper's values (Kästner, Marx, Lambrecht, CASE 2020) are the defaults unless noted.
A `Config` loads from TOML (`Config.from_toml(path)`), is overridden from the command line with
`--set section.field=value` (see `apply_overrides`), and is written into every run folder
(`Config.to_toml()`), so a run is reproducible from its folder alone.

Sections: `arena` (the simulator), `rewards`, `network`, `actor`, `replay`, `learner`, `zenoh`,
`bridge`, `dwa`, `nav`, `evaluation`, `view`.
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.robot import MAX_ANGULAR_VELOCITY, MAX_LINEAR_VELOCITY

STAGES = ("static", "dynamic", "semantic")
NOISE_LEVELS = ("none", "low", "medium", "high")


@dataclass
class RewardConfig:
    """The paper's reward table; every value configurable."""

    goal: float = 100.0  # goal reached (episode ends)
    towards: float = 0.1  # moving towards the goal, |angle to goal| <= towards_angle_deg
    away: float = -0.2  # moving away from the goal, |angle to goal| > towards_angle_deg
    towards_angle_deg: float = 30.0
    collision: float = -100.0  # hit a wall or an obstacle (episode ends)
    human_violation: float = -10.0  # clearance to a human below human_safety_distance
    robot_violation: float = -10.0  # clearance to another robot below robot_safety_distance
    human_safety_distance: float = 0.7  # [m] clearance = centre distance minus both radii
    robot_safety_distance: float = 0.2  # [m]
    # "enter" (default): the violation penalty comes once, on the step the clearance falls below the
    # distance (the events still fire on every step inside); "step": on every step inside a zone (the
    # paper's table read per step). Measured with "step" (runs with 3, 2 and 1 humans, MSE and Huber):
    # the DQN learned to end episodes by crashing (-100) rather than pay a stream of -10s, greedy
    # success fell from ~90 % to 21-58 %; with "enter" the semantic agent reaches 95 % (README).
    violation_penalty: str = "enter"
    # "enter": the share of the penalty each further step inside a zone pays. Measured on `semantic`
    # (from scratch, one run each): 0.02 learned (93.6 % greedy, 11.2 human-zone steps per episode
    # against 13.6 with 0); 0.05 and 0.1 did not (training success <= 25 % after 5 min).
    violation_stay_share: float = 0.0
    # The human-violation penalty of a semantic run's safety phase (learner.safety_env_steps): the
    # paper's -10 per entry teaches little, since a detour around a human's zone costs the agent about
    # as much (discounting and -0.2 steps); measured (2000 greedy semantic episodes, seed 777): the
    # semantic agent's 13.2 steps per episode within 0.7 m of the human fell to 8.8 after 8 min more
    # training with -40 (14.1 with the same 8 min at -10 and a 0.05 stay share); a plain run with the
    # phase has 11.7 with its last weights, 8.3 with the version the learner chooses (the shipped
    # agent; learner.safety_select_*); the static agent 7.4. Trained from scratch with -50 it learned
    # worse (20.4 steps, 88 % success).
    safety_human_violation: float = -40.0
    # Per step inside a human's zone while the goal lies outside every human's zone (rewards.py):
    # time near a human the robot could have avoided. Not in the paper's table (0); a semantic run's
    # safety phase uses safety_human_linger. Measured (2000 greedy semantic episodes on seeds 777 /
    # 4242 / 31337, human-zone steps per episode): a plain run with -2 and an 8 M-step safety phase
    # 6.7 / 7.5 / 7.4 at 92-93 % success, the static agent 7.4 / 7.7 / 7.6, a run with -2 and the
    # former 4 M steps 8.2 / 8.2 / -, and without it (4 M steps, the previous model) 8.3 / 7.5 / 8.4.
    # Charged on every step inside instead (violation_stay_share) it taught the agent to crash or stall.
    human_linger: float = 0.0
    safety_human_linger: float = -2.0


@dataclass
class ArenaConfig:
    """The simulated world: arena, robot, laser, stage contents, episodes."""

    stage: str = "static"  # one of STAGES
    size: float = 4.0  # [m] side of the square arena, walls on its border
    dt: float = 0.1  # [s] simulated time per control step
    physics_substeps: int = 2  # pymunk steps per control step
    timeout_s: float = 100.0  # [s] simulated time before an episode is truncated
    # Robot (Turtlebot3 Burger)
    robot_radius: float = 0.11  # [m] collision radius
    # Goal
    goal_radius: float = 0.05  # [m] the goal disc (0.1 m diameter, as ARENA2D)
    goal_reached_distance: float = 0.15  # [m] centre distance robot-goal that counts as reached
    goal_distance_min: float = 0.5  # [m] new goals at least this far from the robot
    goal_distance_max: float = 2.5  # [m] and at most this far
    # Laser (LDS-01)
    num_beams: int = 360
    range_min: float = 0.12  # [m]
    range_max: float = 3.5  # [m] a beam that hits nothing reads this
    noise: str = "none"  # one of NOISE_LEVELS
    # Spawning: nothing is placed within this free margin [m] of the robot or the goal (beyond both
    # shapes), so every episode starts collision-free and the goal is approachable from all sides.
    spawn_clearance: float = 0.25  # [m]
    # static stage. Defaults keep the stage solvable at 0.15 m/s: 8 obstacles of mean bounding radius
    # ~0.22 m cover ~8 % of the 16 m^2 floor, and spawn_clearance keeps robot and goal free.
    num_static_obstacles: int = 8
    obstacle_size_min: float = 0.05  # [m] half-extent / radius range of static obstacles
    obstacle_size_max: float = 0.4
    obstacle_circle_fraction: float = 0.25  # share of static obstacles that are circles (rest: 3-6 gons)
    # dynamic stage (movers are all slower than the robot's 0.15 m/s, so it can always evade them)
    num_dynamic_obstacles: int = 4
    dynamic_obstacle_radius: float = 0.15  # [m]
    dynamic_obstacle_speed: float = 0.08  # [m/s]
    dynamic_obstacle_turn_rate: float = 0.1  # probability per control step of a heading change of U(+-30 deg)
    # semantic stage: humans (0.1 m/s) and robots (0.1 m/s) are slower than the robot. A human's 0.7 m
    # safety clearance is a 1.01 m centre-distance zone (3.2 m^2 of the 16 m^2 floor each). Measured
    # with the -10 charged every step inside (violation_penalty "step"): with 3 humans (and 2) the DQN,
    # started from the dynamic agent, learned to end episodes by crashing (-100) rather than pay a
    # stream of -10s (training success fell from 78 % to 25 %, collisions rose to 64 %); random
    # driving spends 18 % of its steps inside the zones of 2 humans. One walking human (plus the two
    # robots) leaves room to keep away from it, so the stage stays solvable without violations.
    num_humans: int = 1
    human_radius: float = 0.2  # [m]
    human_speed: float = 0.1  # [m/s]
    human_stop_rate: float = 0.05  # probability per control step that a walking human stops
    human_stop_duration_s: float = 2.0  # [s]
    num_robots: int = 2
    other_robot_radius: float = 0.11  # [m]
    other_robot_speed: float = 0.1  # [m/s]
    other_robot_turn_change_rate: float = 0.1  # probability per control step of a new turn rate U(+-1 rad/s)
    # The onboard camera's pose estimation (common/arena/detection.py), the source of the semantic
    # inputs in training and on the bridge alike. All around by default: with ARENA2D's 90 deg view
    # (set 90) the semantic agent spent 16.9 steps per episode within 0.7 m of the human, with
    # 360 deg 13.6 (2000 greedy episodes; the dynamic agent 16.4, the faster static agent 7.4).
    detection_fov_deg: float = 360.0  # centred on the heading; 360 = all around
    detection_range: float = 3.5  # [m] robot centre to mover centre
    detection_noise: float = 0.05  # [m] std of the reported positions, per axis
    # Observation: None = the stage's own layout (semantic inputs only on `semantic`);
    # True forces the semantic layout on every stage (the curriculum trains one network with it).
    semantic_observation: bool | None = None


@dataclass
class NetworkConfig:
    """The fully connected Q-network (paper: dense layers, a dropout layer, 7 outputs)."""

    # Widths measured on the 2-core machine (learner alone, batch 64, double DQN, 1 thread):
    # 64x64 686-868 updates/s, 128x128 478-614, 256x256 343-385. 64x64 (ARENA2D's own fc net) learns
    # `static` to the success bound in minutes, so it is the default: updates are the bottleneck.
    hidden: list[int] = field(default_factory=lambda: [64, 64])
    dropout: float = 0.0  # ARENA2D used 0.5 after the hidden stack; off by default, configurable


@dataclass
class ActorConfig:
    """One actor process: a batch of arenas stepped with the shared policy."""

    num_envs: int = 16  # arenas per actor process (vectorized)
    n_step: int = 2  # n-step transitions built locally
    chunk_size: int = 64  # transitions per published chunk (>= 50)
    epsilon_start: float = 1.0
    epsilon_end: float = 0.05
    epsilon_decay_steps: int = 100_000  # env steps (all actors together) from start to end
    apex_epsilon: bool = False  # Ape-X per-actor epsilon 0.4^(1 + 7 i / (N - 1)) instead
    apex_alpha: float = 7.0
    apex_base: float = 0.4
    ack_timeout_s: float = 2.0  # resend an unacknowledged chunk after this long
    max_unacked_chunks: int = 64  # the actor waits (backpressure) beyond this many in flight
    torch_threads: int = 1


@dataclass
class ReplayConfig:
    """The central replay service."""

    capacity: int = 1_000_000  # transitions
    min_size: int = 64  # no sampling before this many transitions (the paper's training start)
    samples_per_insert: float = 8.0  # limit on sampled transitions / inserted transitions
    samples_per_insert_tolerance: float = 10_000.0  # transitions of slack around that ratio
    prioritized: bool = False
    priority_alpha: float = 0.6
    priority_beta: float = 0.4
    obs_dtype: str = "float32"  # float32 or float16 storage of observations
    storage_dir: str = ""  # memory-mapped storage; empty = <run_dir>/replay
    stats_period_s: float = 1.0
    obs_capacity_factor: float = 1.1  # observation slots per transition slot (chunks carry ~K + n obs)
    max_actors: int = 4096  # distinct actor ids the dedup table holds (restarted actors may take new ids)
    fsync: bool = False  # msync data + header on every insert: survives power loss, much slower
    insert_queue: int = 256  # pending insert queries; full = zenoh back-pressure on the actors
    sample_queue: int = 64  # pending sample queries
    max_batches_per_request: int = 64  # larger sample requests are refused


@dataclass
class LearnerConfig:
    """The DQN learner (paper's hyperparameters)."""

    discount: float = 0.99
    learning_rate: float = 2.5e-4
    batch_size: int = 64
    target_sync_steps: int = 2000  # learner updates between target-network syncs
    double_dqn: bool = True
    loss: str = "mse"  # mse (paper) or huber
    grad_clip: float = 10.0  # max gradient norm; 0 disables
    average_tau: float = 0.0  # Polyak average of the online weights, evaluated and shipped; 0 = off
    weights_every: int = 50  # broadcast weights after every K updates
    prefetch_batches: int = 16  # batches kept ready ahead of the learner
    batches_per_request: int = 4  # batches fetched per replay query
    # Stopping. The paper stops when the mean success of the last 100 training episodes reaches its
    # "mean success bound" (1.0). Training episodes explore (epsilon 0.05), and with moving obstacles
    # 1.0 is out of reach of a good policy, so the bound here is 0.95 and a greedy gate is added:
    # the run also needs greedy (epsilon 0) success >= the stage's greedy bound over greedy_episodes seeded
    # episodes, checked in-process whenever the training bound is met, in greedy_passes consecutive
    # checks: a greedy DQN policy swings by several points between weight versions, and one lucky
    # check would ship a weaker model.
    success_bound: float = 0.95  # stop when the mean success of the last 100 episodes reaches it
    # Greedy bounds per stage, a little above the stage's bar (static 0.95, dynamic and semantic 0.90)
    # because the gate's estimate is noisy (200 episodes); 0 = the paper's rule alone.
    greedy_bound_static: float = 0.96
    greedy_bound_dynamic: float = 0.92
    greedy_bound_semantic: float = 0.92
    greedy_episodes: int = 200
    greedy_every_s: float = 60.0  # also evaluate greedily this often, for the learning curve; 0 = off
    greedy_passes: int = 2  # consecutive gate checks (each on newer weights) that must all pass
    greedy_recheck_s: float = 20.0  # at most one gate check per this many seconds
    greedy_seed: int = 1_000_003  # evaluation episodes are seeded apart from the actors' (and reports')
    success_window: int = 100
    # Safety phase: when a run whose last stage is `semantic` meets its bounds, the actors restart with
    # rewards.safety_human_violation and rewards.safety_human_linger as the human-violation penalties,
    # training goes on for this many more env steps, and the run stops at the next time the bounds are
    # met again. 0 = no such phase. 8 M rather than 4 M: with the linger penalty, 4 M left the avoidable
    # zone time where it was (see rewards.human_linger).
    safety_env_steps: int = 8_000_000
    # During the safety phase the learner screens its weights this often (learner time) on
    # safety_select_episodes greedy semantic episodes (greedy_seed), confirms a screen that beats the
    # kept version on safety_confirm_episodes more (greedy_seed + 1), and ships the version with the
    # fewest human-violation steps per episode over both among those reaching greedy_bound_semantic,
    # not the last one (learner/safest.py says why); 0 = ship the last weights.
    safety_select_every_s: float = 30.0
    safety_select_episodes: int = 500
    safety_confirm_episodes: int = 1500
    max_env_steps: int = 0  # 0 = no limit
    max_minutes: float = 0.0  # 0 = no limit
    checkpoint_every_s: float = 60.0
    device: str = "cpu"
    seed: int = 0
    actors_per_core: int = 1
    num_actors: int = 0  # 0 = actors_per_core x CPU cores
    run_dir: str = ""  # empty = runs/<stage>-<timestamp>
    init_model: str = ""  # a model file to start the network from (same layout); empty = random init
    actor_niceness: int = 10  # actor processes run at this nice level above the learner's, so updates get the CPU first
    curriculum: bool = False  # set by --stage curriculum: static -> dynamic -> semantic, semantic layout throughout

    def greedy_bound(self, stage: str) -> float:
        """The greedy gate's success bound on `stage`."""
        return getattr(self, f"greedy_bound_{stage}")


@dataclass
class ZenohConfig:
    """Zenoh sessions. The embedded default is peer mode on loopback, multicast scouting off."""

    mode: str = "peer"  # peer or client (client: connect to a router)
    listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:0"])
    connect: list[str] = field(default_factory=list)
    namespace: str = "arenaz"  # every key lives under <namespace>/<run_id>/...
    run_id: str = ""  # empty = generated by the learner
    # TLS for multi-machine runs (endpoints then use tls/host:port)
    tls_root_ca: str = ""
    tls_certificate: str = ""
    tls_private_key: str = ""
    tls_verify_name: bool = True
    tls_mutual: bool = True  # mutual TLS: peers must present a certificate signed by tls_root_ca
    shared_memory: bool = True
    # Security default: listening on a non-loopback address must be switched on explicitly
    listen_beyond_loopback: bool = False
    link_lease_ms: int = 3000  # a silent peer is declared dead after this long (liveliness)


@dataclass
class BridgeConfig:
    """The hardware-less Turtlebot3 bridge."""

    robot_namespace: str = ""  # e.g. tb3_0: keys tb3_0/scan, tb3_0/cmd_vel, ...
    # Where the bridge listens and the agent and planners connect when no --listen / --connect (and no
    # zenoh.listen / zenoh.connect) is given, so they find each other out of the box; 7447 is zenoh's port.
    endpoint: str = "tcp/127.0.0.1:7447"
    cmd_vel_type: str = "Twist"  # Twist or TwistStamped
    scan_rate_hz: float = 5.0
    odom_rate_hz: float = 20.0
    max_linear_velocity: float = MAX_LINEAR_VELOCITY  # [m/s]
    max_angular_velocity: float = MAX_ANGULAR_VELOCITY  # [rad/s]
    max_linear_acceleration: float = 2.5  # [m/s^2]
    max_angular_acceleration: float = 3.2  # [rad/s^2]
    watchdog_s: float = 0.5
    odom_drift_linear: float = 0.01  # relative std of wheel odometry distance error
    odom_drift_angular: float = 0.02  # relative std of odometry heading error
    marker_noise: float = 0.02  # [m] std of the camera's goal-position estimate
    marker_dropout: float = 0.1  # probability a marker detection is missed
    camera_rate_hz: float = 10.0  # marker and pose-estimation detections per simulated second
    time_factor: float = 1.0  # simulated seconds per wall second; 0 = as fast as possible


@dataclass
class DwaConfig:
    """Dynamic Window Approach (Fox, Burgard, Thrun 1997); Turtlebot3 navigation defaults where they fit.

    Velocity limits, control rate and time-out are the agent's (action table |v| <= 0.15 m/s,
    |w| <= 1.5 rad/s, 10 Hz, evaluation.time_limit_s), so the comparison is fair.
    """

    max_linear_velocity: float = 0.15  # [m/s] same limits as the agent's action table
    min_linear_velocity: float = -0.15  # [m/s] the agent drives backwards at 0.15 m/s too
    max_angular_velocity: float = 1.5  # [rad/s] the agent's "strong left/right"
    linear_acceleration: float = 2.5  # [m/s^2] TB3 acc_lim_x; also the braking deceleration
    angular_acceleration: float = 3.2  # [rad/s^2] TB3 acc_lim_theta; also the angular braking
    control_rate_hz: float = 10.0  # the agent's rate (arena.dt = 0.1 s); the window spans one period
    linear_samples: int = 21  # TB3 vx_samples 20, odd so that v = 0 is sampled exactly
    angular_samples: int = 41  # TB3 vtheta_samples 40, odd so that w = 0 is sampled exactly
    sim_time: float = 1.5  # [s] rollout horizon (TB3 sim_time)
    sim_dt: float = 0.1  # [s] rollout step (0.015 m of arc at full speed)
    heading_weight: float = 0.8  # Fox's alpha: heading to the goal at the predicted pose, in [0, 1]
    clearance_weight: float = 0.2  # Fox's beta: clearance along the arc, capped at clearance_cap
    velocity_weight: float = 0.2  # Fox's gamma: forward speed / max speed
    progress_weight: float = 1.0  # goal-distance reduction over the horizon (ROS goal_distance_bias)
    clearance_cap: float = 0.5  # [m] clearance at or above this scores 1 (normalises Fox's dist term)
    safety_margin: float = 0.03  # [m] added to the robot radius for collision checks
    goal_tolerance: float = 0.05  # [m] stop when the goal is this close (TB3 xy_goal_tolerance)


@dataclass
class NavConfig:
    """The traditional stack: global planner on the static map + DWA."""

    grid_resolution: float = 0.05  # [m] cell size of the pre-built map (TB3 map resolution)
    inflation: float = 0.05  # [m] beyond the robot radius: cells there cost more, but stay passable
    inflation_cost: float = 5.0  # extra cost factor at the inscribed radius, falling linearly to 0
    replan_period_s: float = 1.0  # [s] global replanning period (move_base planner_frequency 1 Hz)
    lookahead: float = 0.4  # [m] local goal distance along the path
    blocked_distance: float = 0.6  # [m] laser points on the path within this distance ahead => blocked
    laser_obstacle_radius: float = 0.05  # [m] laser points marked on the map (around the hit) on replans


@dataclass
class EvaluationConfig:
    """The evaluation protocol."""

    time_limit_s: float = 60.0  # [s] simulated; the paper's cut-off, the same for every planner
    num_goals: int = 10  # paper protocol: goals at distances spaced evenly in [min, max]
    runs_per_goal: int = 3  # paper protocol: runs per goal (movers re-seeded per run)
    goal_distance_min: float = 0.2  # [m]
    goal_distance_max: float = 2.5  # [m]
    start_x: float = -1.5  # [m] the paper protocol's fixed start (arena centred at the origin)
    start_y: float = -1.5  # [m]
    start_theta: float = 0.785  # [rad] facing the arena's centre
    seeded_scenarios: int = 100  # scenarios per stage in the seeded protocol
    seed: int = 0  # the protocol seed: every scenario (layout, goals, mover seeds) derives from it
    out_dir: str = ""  # empty = runs/eval-<timestamp>


@dataclass
class ViewConfig:
    """Rerun live view."""

    max_rate_hz: float = 5.0  # arena frames per second of wall time (the rest are skipped); 0 = every call
    web_port: int = 9090  # HTTP port of the web viewer (--web), on 127.0.0.1
    dashboard_rate_hz: float = 2.0  # training dashboard points per second of wall time


@dataclass
class Config:
    arena: ArenaConfig = field(default_factory=ArenaConfig)
    rewards: RewardConfig = field(default_factory=RewardConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    actor: ActorConfig = field(default_factory=ActorConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    bridge: BridgeConfig = field(default_factory=BridgeConfig)
    dwa: DwaConfig = field(default_factory=DwaConfig)
    nav: NavConfig = field(default_factory=NavConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    view: ViewConfig = field(default_factory=ViewConfig)

    # ---- loading and saving -------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Config:
        return _from_dict(cls, data, "")

    @classmethod
    def from_stored(cls, data: dict[str, Any]) -> tuple[Config, list[str]]:
        """The config stored with a model by an earlier version: keys this version no longer has are
        dropped (their names returned, for a warning) rather than refused; values are still checked."""
        dropped: list[str] = []
        return _from_dict(cls, data, "", dropped), dropped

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
        if self.arena.stage not in STAGES:
            raise ConfigError(f"unknown stage {self.arena.stage!r}; allowed: {', '.join(STAGES)}")
        if self.arena.noise not in NOISE_LEVELS:
            raise ConfigError(f"unknown noise level {self.arena.noise!r}; allowed: {', '.join(NOISE_LEVELS)}")
        if self.actor.chunk_size < 1 or self.actor.n_step < 1:
            raise ConfigError("actor.chunk_size and actor.n_step must be >= 1")
        if self.replay.capacity < self.replay.min_size:
            raise ConfigError("replay.capacity must be >= replay.min_size")
        if (self.learner.safety_select_every_s < 0 or self.learner.safety_select_episodes < 1
                or self.learner.safety_confirm_episodes < 0):
            raise ConfigError("learner.safety_select_every_s must be >= 0, learner.safety_select_episodes >= 1 "
                              "and learner.safety_confirm_episodes >= 0")
        if self.learner.safety_env_steps < 0:
            raise ConfigError("learner.safety_env_steps must be >= 0 (0 = no safety phase)")
        return self


class ConfigError(ValueError):
    """A configuration value that cannot be used; the message says which and why."""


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
        parts = key.strip().split(".")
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
