"""`python -m deploy.agent --model PATH`: the trained policy driving a (simulated or real) Turtlebot3.

The same `common.policy.Policy` the actors use, fed by the observation packer (`deploy.control.packer`):
it subscribes to `[ns/]scan`, `[ns/]odom`, the goal - `/goal_pose` (geometry_msgs/PoseStamped, as
RViz2's "2D Goal Pose" and Nav2 publish it, in any frame `/tf` and `/tf_static` resolve to the
odometry's frame) or the simulated camera's `[ns/]marker/goal` - and `[ns/]detections/{humans,robots}`
(none on a real robot: nothing seen), keeps ROS time (`deploy.bridge.clock`: the wall clock, or with
`--use-sim-time` the simulated clock on `clock`), and at every control instant (every `arena.dt` of
that time) packs the observation in the model's layout, picks the greedy action and publishes its
(v, w) from the action table on `[ns/]cmd_vel`, as the type the robot wants (`deploy.control.cmd_vel`).
When the goal is within `--goal-tolerance` (the marker's distance for a marker goal, the
odometry-tracked one for a goal pose) it says so, stops the robot (zero cmd_vel) and holds until a
new goal appears (or exits with `--exit-on-goal`). Its state (waiting for what, driving, goal
reached) goes to `/diagnostics` and its log (`deploy.control.state`).

What the model was trained for comes from the model file alone, never from what else is on the
network: its observation layout (`metadata["layout"]`) and the arena it was trained in
(`metadata["config"]["arena"]`: the control period `dt`, the laser's range limits, the body radii and
the goal-reached distance; a model that stores no config gets this version's defaults, and says so).
`--stage S` is a check: a model whose layout is not stage S's is refused (exit code 2, both layouts named).

`--policy scripted` swaps the network for a go-to-goal controller with the same interface
(`act(obs, epsilon, rng)` over the same 7 actions), for tests and for when no model exists yet; it
takes its layout and arena from the config (`--stage`, `--set arena.*`).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import threading
import time

import numpy as np
import zenoh

from common.arena.actions import ACTIONS
from common.arena.observation import ObservationLayout, arena_layout, layout_for
from common.cli import EXIT_CONFIG_ERROR, ConfigFlag, add_config_flags
from common.config import ArenaConfig, Config, ConfigError
from common.transport import in_arrival_order, session_scope, undeclare
from deploy.bridge.clock import make_clock, seconds_to_ns
from deploy.bridge.latency import CONTROL_ATTACHMENT
from deploy.bridge.wire import RosWire
from deploy.cli import robot_parser, start_robot_process
from deploy.control.cmd_vel import resolve_cmd_vel_type
from deploy.control.node import ControlInstants, run_paced
from deploy.control.packer import GOAL_POSE, ObservationPacker, PackerError
from deploy.control.state import (
    DIAGNOSTICS_TOPIC,
    DRIVING,
    GOAL_REACHED,
    STOPPED,
    WAITING,
    StateReporter,
    waiting_for,
)
from deploy.ros import messages as ros
from deploy.ros.graph import CLOCK_QOS, DEFAULT_QOS, SENSOR_DATA_QOS, TF_QOS, TF_STATIC_QOS
from deploy.ros.tf import TfListener

log = logging.getLogger("deploy.agent")

STOP_ACTION = 2  # ACTIONS[2] is (0, 0)
STAGE_FLAG = ConfigFlag("--stage", "arena.stage", str, None,
                        "refuse a model whose observation layout is not this stage's (with --policy scripted: "
                        "the layout to pack)")
# What the agent takes from the arena a model was trained in (`trained_arena`), not from its own config
TRAINED_FIELDS = ("dt", "range_min", "range_max", "robot_radius", "human_radius", "other_robot_radius",
                  "goal_reached_distance")


class ScriptedPolicy:
    """Go-to-goal over the 7 discrete actions: turn towards the goal, then drive forward.

    Same interface as `common.policy.Policy` (`layout`, `act(obs, epsilon, rng)` -> (N,) int64).
    """

    def __init__(self, layout: ObservationLayout):
        self.layout = layout
        self.version = 0

    def act(self, obs: np.ndarray, epsilon: float, rng: np.random.Generator) -> np.ndarray:
        obs = np.atleast_2d(np.asarray(obs, dtype=np.float32))
        angle = obs[:, self.layout.goal.start + 1]
        actions = np.zeros(obs.shape[0], dtype=np.int64)  # Forward
        actions[angle > 0.15] = 3  # Left
        actions[angle < -0.15] = 4  # Right
        actions[angle > 0.6] = 5  # Strong Left
        actions[angle < -0.6] = 6  # Strong Right
        return actions


def trained_arena(metadata: dict) -> tuple[ArenaConfig, bool]:
    """The arena a model was trained in, from its metadata's stored config, and whether it stores one
    (False: this version's defaults). Raises ValueError when the stored arena is not a valid one."""
    stored = (metadata.get("config") or {}).get("arena") if isinstance(metadata.get("config"), dict) else None
    if not isinstance(stored, dict):
        return ArenaConfig(), False
    try:
        config, _dropped = Config.from_stored({"arena": stored})
        return config.validate().arena, True
    except ConfigError as e:
        raise ValueError(f"the model's stored arena config is not valid: {e}") from None


def ignored_arena_settings(configured: ArenaConfig, trained: ArenaConfig) -> list[str]:
    """The `arena.*` values the agent's own config sets (differing from the defaults) that the model
    overrides: they have no effect, which the agent says."""
    default = ArenaConfig()
    return [f"arena.{name} = {getattr(configured, name)!r} (the model's: {getattr(trained, name)!r})"
            for name in TRAINED_FIELDS
            if getattr(default, name) != getattr(configured, name) != getattr(trained, name)]


class Agent:
    """The policy on the robot's topics; `run` is the clock-paced control loop (`deploy.control.node`) on
    the caller's thread, `step` one control instant.

    Args:
        config: the agent's Config (`bridge.robot_namespace`, the `ros` section).
        session: an open zenoh session (the caller closes it).
        policy: a `common.policy.Policy` or `ScriptedPolicy`.
        arena: the arena the policy was trained in (`trained_arena`): control period, laser limits, radii.
        cmd_vel_type: "Twist" or "TwistStamped" (`deploy.control.cmd_vel.resolve_cmd_vel_type`).
        goal_tolerance: [m] the goal distance that counts as reached; None = arena.goal_reached_distance.
    """

    def __init__(self, config: Config, session: zenoh.Session, policy, arena: ArenaConfig, cmd_vel_type: str,
                 goal_tolerance: float | None = None):
        self.config = config
        self.policy = policy
        self.layout: ObservationLayout = policy.layout
        namespace, ros2dds_namespace = config.bridge.robot_namespace, config.bridge.ros2dds_namespace
        self.topics = ros.topics(namespace, ros2dds_namespace)
        self.cmd_vel_type = cmd_vel_type
        self.goal_tolerance = arena.goal_reached_distance if goal_tolerance is None else goal_tolerance
        self.period_ns = seconds_to_ns(arena.dt)
        self.packer = ObservationPacker.for_arena(self.layout, arena, frame_prefix=namespace.strip("/"))
        self.tf = TfListener(session, self.topics.tf, self.topics.tf_static)  # resolves goal_pose frames
        self.rng = np.random.default_rng(0)
        self._lock = threading.Lock()
        self.rejected: dict[str, int] = {}
        self.steps = 0
        self.goals_reached = 0
        self.holding = False  # at the goal: zero commands until a new goal shows up
        self.held_goal_poses = 0  # the packer's goal-pose count when the hold began
        self.reached_message = ""  # the goal-reached state's message, set when the hold began
        self.exit_on_goal = False
        self.max_sim_ns: int | None = None
        self.progress_every_s = 5.0
        self.next_progress = time.monotonic() + self.progress_every_s
        self.instants = ControlInstants(self.period_ns)
        self.wire = RosWire(session)
        self.wire.advertise(self.topics.cmd_vel, ros.CMD_VEL_TYPES[self.cmd_vel_type])
        ros.encode_cmd_vel(0.0, 0.0, self.cmd_vel_type, 0)  # its serializer built now, not at the first step
        self.state = StateReporter(self.wire, ros.ros_key(DIAGNOSTICS_TOPIC, namespace, ros2dds_namespace), namespace)
        self.clock = make_clock(session, config.ros.use_sim_time, self.topics.clock)
        t = self.topics
        handlers = {
            t.scan: (ros.LASER_SCAN, ros.decode_scan, self.packer.on_scan),
            t.odom: (ros.ODOMETRY, ros.decode_odometry, self.packer.on_odom),
            t.goal: (ros.POINT_STAMPED, ros.decode_point, self.packer.on_goal),
            t.goal_pose: (ros.POSE_STAMPED, ros.decode_pose_stamped,
                          lambda m: self.packer.on_goal_pose(m, self.tf.buffer.lookup_planar)),
            t.humans: (ros.POSE_ARRAY, ros.decode_pose_array, lambda m: self.packer.on_detections("human", m)),
            t.robots: (ros.POSE_ARRAY, ros.decode_pose_array, lambda m: self.packer.on_detections("robot", m)),
        }
        self._subs = [session.declare_subscriber(key, in_arrival_order(self._callback(key, *h)))
                      for key, h in handlers.items()]
        # Every topic announced as zenoh-bridge-ros2dds would (deploy.ros.graph; RosWire.advertise announces
        # the publishers), so a ROS 2 host sees them with their types
        qos = {t.scan: SENSOR_DATA_QOS}
        for key, (msgtype, _, _) in handlers.items():
            self.wire.subscribes(key, msgtype, qos.get(key, DEFAULT_QOS))
        self.wire.subscribes(t.tf, ros.TF_MESSAGE, TF_QOS)
        self.wire.subscribes(t.tf_static, ros.TF_MESSAGE, TF_STATIC_QOS)
        if config.ros.use_sim_time:
            self.wire.subscribes(t.clock, ros.CLOCK, CLOCK_QOS)

    def _callback(self, key, msgtype, decode, apply):
        def on_sample(sample: zenoh.Sample) -> None:
            # Decoding and packer updates only: no zenoh calls, no blocking in a callback.
            payload = sample.payload.to_bytes()
            try:
                msg = decode(payload)
                with self._lock:
                    apply(msg)
            except (ros.RosDecodeError, PackerError) as e:
                n = self.rejected[key] = self.rejected.get(key, 0) + 1
                if n <= 5 or n % 1000 == 0:
                    log.warning("rejected %s sample (%d so far): %s", key, n, e)
                return
            self.wire.received(key, msgtype, payload, getattr(msg, "stamp_ns", 0))
        return on_sample

    def publish_command(self, v: float, w: float, control_ns: int, scan_ns: int) -> None:
        self.wire.publish(self.topics.cmd_vel, ros.encode_cmd_vel(v, w, self.cmd_vel_type, control_ns), control_ns,
                          attachment=CONTROL_ATTACHMENT.pack(control_ns, scan_ns))

    def run(self, stop: threading.Event, exit_on_goal: bool = False, max_sim_s: float | None = None,
            progress_every_s: float = 5.0) -> str:
        """Control until stopped; returns "goal_reached" (with exit_on_goal), "stopped" or "time_limit"
        (`max_sim_s` seconds of the agent's ROS time since its first control instant)."""
        self.exit_on_goal = exit_on_goal
        self.max_sim_ns = seconds_to_ns(max_sim_s) if max_sim_s is not None else None
        self.progress_every_s = progress_every_s
        self.next_progress = time.monotonic() + progress_every_s
        if self.clock.now_ns is None:
            self.state.report(WAITING, waiting_for([self.clock.name]), 0, self._details)
        return run_paced(self.clock, self.instants, self.step, stop)

    @property
    def skipped_steps(self) -> int:
        """Control instants missed because the agent fell behind the clock."""
        return self.instants.skipped

    def step(self, control_ns: int) -> str | None:
        """One control instant: pack, decide (or hold at the goal), publish, report; a result ends the run."""
        with self._lock:
            missing = self.packer.missing()
            if not missing:
                obs = self.packer.observation(control_ns)
                distance = self.packer.arrival_distance()
                source = self.packer.goal_source
                goal_poses = self.packer.goal_poses
                marker = self.packer.marker_distance
            scan_ns = self.packer.scan_stamp_ns or 0
        if missing:
            self.publish_command(0.0, 0.0, control_ns, scan_ns)  # keeps the robot still, and alive
            self.state.report(WAITING, waiting_for(missing), control_ns, self._details)
            return None
        if self.holding and (goal_poses != self.held_goal_poses if source == GOAL_POSE
                             else marker is not None and marker > 2 * self.goal_tolerance):
            log.info("new goal at %.2f m: driving again", distance)
            self.holding = False
        if distance <= self.goal_tolerance:
            if not self.holding:
                self.goals_reached += 1
                log.info("goal reached (%s goal at %.3f m <= %.3f m) at t=%.2f s: stopping the robot",
                         source, distance, self.goal_tolerance, control_ns / 1e9)
                self.holding = True
                self.held_goal_poses = goal_poses
                self.reached_message = (f"goal reached: {distance:.2f} m from it "
                                        f"(tolerance {self.goal_tolerance:.2f} m)")
            self.publish_command(0.0, 0.0, control_ns, scan_ns)
            self.state.report(GOAL_REACHED, self.reached_message, control_ns, self._details)
            return "goal_reached" if self.exit_on_goal else None
        action = STOP_ACTION if self.holding else int(self.policy.act(obs[None], 0.0, self.rng)[0])
        self.publish_command(ACTIONS[action].v, ACTIONS[action].w, control_ns, scan_ns)
        self.steps += 1
        if self.holding:
            self.state.report(GOAL_REACHED, self.reached_message, control_ns, self._details)
        else:
            self.state.report(DRIVING, f"driving to the {source} goal", control_ns, self._details)
        if time.monotonic() >= self.next_progress:
            self.next_progress = time.monotonic() + self.progress_every_s
            log.info(self.progress_line(control_ns, action))
        start_ns = self.instants.start_ns
        if self.max_sim_ns is not None and start_ns is not None and control_ns - start_ns >= self.max_sim_ns:
            return "time_limit"
        return None

    def _details(self) -> tuple[tuple[str, str], ...]:
        """A report's details: the goal's distance and angle (once there is one), the counters."""
        details = {"cmd_vel_type": self.cmd_vel_type, "layout": self.layout.name, "steps": self.steps,
                   "goals_reached": self.goals_reached, "skipped_steps": self.skipped_steps,
                   "rejected": sum(self.rejected.values()), "markers_ignored": self.packer.markers_ignored}
        with self._lock:
            if not self.packer.missing():
                d, a = self.packer.goal_relative()
                details.update(goal_distance_m=f"{d:.3f}", goal_angle_deg=f"{math.degrees(a):.1f}",
                               goal_source=self.packer.goal_source)
        return tuple((k, str(v)) for k, v in details.items())

    def progress_line(self, now_ns: int, action: int) -> str:
        d, a = self.packer.goal_relative()
        return (f"t={now_ns / 1e9:.1f} s, steps {self.steps} (skipped {self.skipped_steps}), goal {d:.2f} m at "
                f"{math.degrees(a):.0f} deg, action {ACTIONS[action].name}, rejected {sum(self.rejected.values())}")

    def stop(self) -> None:
        """Leave the robot standing (one zero command) and say so (the state `stopped`)."""
        now = self.clock.now_ns or 0
        self.publish_command(0.0, 0.0, now, 0)
        self.state.report(STOPPED, "stopped", now, self._details)

    def close(self) -> None:
        undeclare(*self._subs)
        self.tf.close()
        self.clock.close()
        self.wire.close()


def build_parser() -> argparse.ArgumentParser:
    parser = robot_parser("python -m deploy.agent", "Drive a Turtlebot3 (the deploy bridge or a real one behind "
                                                    "zenoh-bridge-ros2dds) with a trained model. See docs/deploy.md.")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--model", metavar="PATH", help="model file saved by the learner (common.network.save_model)")
    source.add_argument("--policy", choices=("scripted",), help="a scripted go-to-goal controller instead of a model")
    add_config_flags(parser, (STAGE_FLAG,))
    parser.add_argument("--goal-tolerance", type=float, default=None, metavar="M",
                        help="goal distance that counts as reached (default: the model's arena.goal_reached_distance)")
    parser.add_argument("--exit-on-goal", action="store_true", help="exit once the goal is reached")
    parser.add_argument("--max-sim-seconds", type=float, default=None, metavar="S",
                        help="stop after S seconds of ROS time (simulated time with --use-sim-time)")
    return parser


def load_policy(args: argparse.Namespace, config: Config):
    """(policy, the arena it was trained in) for --model or --policy scripted; ValueError or
    FileNotFoundError say why a model is refused."""
    a = config.arena
    if args.policy == "scripted":
        return ScriptedPolicy(arena_layout(a)), a
    from common.policy import Policy  # torch only when a model is used

    policy = Policy.from_model_file(args.model)
    arena, stored = trained_arena(policy.metadata)
    if args.stage is not None:
        # --stage says whether the inputs are semantic; the model's layout says the rest (beams, motion)
        expected = layout_for(args.stage, policy.layout.num_beams, a.semantic_observation)
        if policy.layout.semantic != expected.semantic:
            raise ValueError(f"{args.model} has observation layout {policy.layout.name}, but --stage {args.stage} "
                             f"packs {expected.name}")
    log.info("model %s: layout %s, stage %s, weights version %s, trained with control period %.2f s, laser "
             "%.2f-%.2f m%s", args.model, policy.layout.name, policy.metadata.get("stage", "?"), policy.version,
             arena.dt, arena.range_min, arena.range_max, "" if stored else " (it stores no config: the defaults)")
    for ignored in ignored_arena_settings(a, arena):
        log.warning("%s is not used: the agent takes it from the model", ignored)
    return policy, arena


def main(argv: list[str] | None = None) -> int:
    args, config, stop = start_robot_process(build_parser(), argv, listen=False)
    try:
        policy, arena = load_policy(args, config)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: refusing the model: {e}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    with session_scope(config.zenoh) as session:
        topics = ros.topics(config.bridge.robot_namespace, config.bridge.ros2dds_namespace)
        cmd_vel_type = resolve_cmd_vel_type(session, topics.cmd_vel, config.ros.cmd_vel_type,
                                            config.ros.cmd_vel_discovery_s)
        agent = Agent(config, session, policy, arena, cmd_vel_type, args.goal_tolerance)
        result = "stopped"
        try:
            log.info("agent up: cmd_vel %s on %s, goal on %s or %s, control period %.2f s of %s",
                     agent.cmd_vel_type, agent.topics.cmd_vel, agent.topics.goal_pose, agent.topics.goal, arena.dt,
                     agent.clock.name)
            result = agent.run(stop, exit_on_goal=args.exit_on_goal, max_sim_s=args.max_sim_seconds)
        finally:
            agent.stop()
            print(json.dumps({"agent": result, "steps": agent.steps, "skipped_steps": agent.skipped_steps,
                              "goals_reached": agent.goals_reached, "rejected": agent.rejected}), flush=True)
            agent.close()
    return 0
