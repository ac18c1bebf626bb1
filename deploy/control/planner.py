"""Classic planners as controllers, the in-process ("direct") run loop, and the planner process.

Controllers (`make_controller`) turn what the robot senses into a velocity command every control
period (10 Hz, as the agent):

| kind    | sees                                              | does |
|---------|---------------------------------------------------|------|
| `dwa`   | laser scan, odometry, the goal (marker)           | `DWAPlanner` straight to the goal, map-free |
| `nav`   | the same + the pre-built map of the static world  | `NavStack`: A* on the map, DWA along the path |
| `model` | the agent's observation (laser, goal, semantics)  | greedy DQN policy, the action table's (v, w) |

`Sensed` is what a controller gets: poses are in the map frame. Through the bridge the pose is the
start pose composed with the bridge's odometry (the stack's localization, see `deploy/baselines/nav.py`); the
goal is the marker's estimate, tracked in the odom frame between detections as the agent's packer
does. In the direct mode (`run_direct`, used by tests and by `deploy.evaluate --direct`) the same
controllers drive an in-process `ArenaWorld` with the same drive limits, wheel odometry, laser and
noise as the bridge, and the same 60 s limit.

`python -m deploy.planner --kind dwa|nav` is the planner PROCESS: it drives the bridge through the
same zenoh topics as `python -m deploy.agent` (scan, odom, marker/goal in; cmd_vel out).
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import math
import sys
import threading
import time
import zlib
from dataclasses import dataclass

import numpy as np
import zenoh

from common.arena.actions import ACTIONS
from common.arena.laser import cast_scan
from common.arena.noise import apply_noise
from common.arena.observation import layout_for
from common.arena.scenario import Scenario
from common.arena.world import ArenaWorld
from common.config import Config, with_robot_endpoint
from deploy.baselines.dwa import DWAPlanner, beam_angles
from deploy.baselines.nav import NavStack
from deploy.bridge.robot import DiffDrive, DriveLimits, WheelOdometry
from deploy.evaluation.metrics import Trajectory
from deploy.ros import messages as ros

log = logging.getLogger("deploy.planner")

CLASSIC_KINDS = ("dwa", "nav")


@dataclass
class Sensed:
    """One control step's inputs (map frame)."""

    now: float  # [s] simulated time since the run started
    pose: tuple[float, float, float]  # estimated (x, y, theta)
    velocity: tuple[float, float]  # measured (v, w)
    ranges: np.ndarray  # (B,) laser ranges, beam i at angles[i]
    angles: np.ndarray  # (B,)
    goal: tuple[float, float]  # goal estimate (x, y)
    human: tuple[float, float] | None = None  # (clearance, angle) of the nearest human, model only
    robot: tuple[float, float] | None = None


@dataclass(frozen=True)
class Command:
    v: float
    w: float
    status: str  # "ok", "goal", "recovery", "no path" (ends the run as an error)
    reason: str = ""


class DwaController:
    """DWA alone: the goal in the robot frame, obstacles from the laser."""

    name = "dwa"

    def __init__(self, config: Config):
        self.config = config
        self.planner = DWAPlanner(config.dwa, config.arena.robot_radius, config.arena.range_max)

    def start(self, scenario: Scenario, pose: tuple[float, float, float]) -> None:
        del scenario, pose  # map-free: nothing to prepare

    def act(self, s: Sensed) -> Command:
        x, y, th = s.pose
        dx, dy = s.goal[0] - x, s.goal[1] - y
        c, sn = math.cos(th), math.sin(th)
        d = self.planner.decide(s.ranges, s.angles, (c * dx + sn * dy, -sn * dx + c * dy), s.velocity)
        return Command(d.v, d.w, d.status)


class NavController:
    """The traditional stack (global planner on the static map + DWA)."""

    name = "nav"

    def __init__(self, config: Config):
        self.config = config
        self.stack: NavStack | None = None

    def start(self, scenario: Scenario, pose: tuple[float, float, float]) -> None:
        """Build the pre-built map of the scenario's static world; the first `act` plans to its goal."""
        del pose
        self.stack = NavStack.from_scenario(self.config, scenario)

    def act(self, s: Sensed) -> Command:
        if self.stack is None:
            raise RuntimeError("NavController.act before start()")
        c = self.stack.step(s.pose, s.velocity, s.ranges, s.angles, s.now, goal=s.goal)
        return Command(c.v, c.w, c.status, c.reason)


class ModelController:
    """A trained DQN model, greedy (for the direct mode; through the bridge it is `deploy.agent`)."""

    def __init__(self, config: Config, path: str):
        from common.policy import Policy  # torch only where a model is evaluated

        self.config = config
        self.policy = Policy.from_model_file(path)
        self.layout = self.policy.layout
        self.name = path

    def start(self, scenario: Scenario, pose: tuple[float, float, float]) -> None:
        del scenario, pose

    def act(self, s: Sensed) -> Command:
        x, y, th = s.pose
        dx, dy = s.goal[0] - x, s.goal[1] - y
        angle = math.atan2(dy, dx) - th
        angle = math.atan2(math.sin(angle), math.cos(angle))
        ranges = np.clip(np.asarray(s.ranges, dtype=np.float32), self.config.arena.range_min,
                         self.config.arena.range_max)
        obs = self.layout.pack(ranges, math.hypot(dx, dy), angle, human=s.human, robot=s.robot)
        action = int(self.policy.greedy(obs[None])[0])
        return Command(ACTIONS[action].v, ACTIONS[action].w, "ok")


def make_controller(planner: str, config: Config):
    """`dwa`, `nav`, or a model file path."""
    if planner == "dwa":
        return DwaController(config)
    if planner == "nav":
        return NavController(config)
    return ModelController(config, planner)


def compose(start: tuple[float, float, float], odom: tuple[float, float, float]) -> tuple[float, float, float]:
    """The map pose of an odometry pose whose frame origin is `start` (odom starts at 0, 0, 0)."""
    sx, sy, st = start
    ox, oy, ot = odom
    c, s = math.cos(st), math.sin(st)
    th = st + ot
    return sx + c * ox - s * oy, sy + s * ox + c * oy, math.atan2(math.sin(th), math.cos(th))


def case_seed(case_id: str, salt: int = 0) -> int:
    """A stable per-case seed (odometry drift, laser noise): the same for every planner."""
    return zlib.crc32(case_id.encode()) ^ (salt * 0x9E3779B1 & 0xFFFFFFFF)


def out_of_arena(xy: tuple[float, float], size: float) -> bool:
    half = size / 2
    return not (-half <= xy[0] <= half and -half <= xy[1] <= half)


def run_direct(controller, scenario: Scenario, config: Config, case_id: str = "case") -> Trajectory:
    """One run of `controller` in an in-process ArenaWorld (no zenoh): the fallback/test mode.

    Same loop as the bridge: the drive's velocity and acceleration limits, wheel odometry with drift
    (seeded from `case_id`, the same for every planner), the laser with `arena.noise`, control at
    `1 / arena.dt`, and the run ends at the goal, at `evaluation.time_limit_s`, outside the arena, or
    when the controller reports "no path".
    """
    arena = config.arena
    dt = arena.dt
    world = ArenaWorld(config, np.random.default_rng(0))
    world.load(copy.deepcopy(scenario))
    drive = DiffDrive(DriveLimits.from_config(config.bridge), config.bridge.watchdog_s)
    odom = WheelOdometry(config.bridge.odom_drift_linear, config.bridge.odom_drift_angular,
                         np.random.default_rng(case_seed(case_id, 1)))
    noise_rng = np.random.default_rng(case_seed(case_id, 2))
    angles = beam_angles(arena.num_beams)
    start = tuple(float(v) for v in scenario.robot_pose)
    controller.start(scenario, start)
    limit = config.evaluation.time_limit_s
    t_log, xy_log, contact_log, human_log, robot_log, theta_log = [], [], [], [], [], []
    outcome = "timeout"
    steps = int(round(limit / dt))
    for k in range(steps + 1):
        now = k * dt
        pose = world.robot_pose
        t_log.append(now)
        xy_log.append(pose[:2])
        theta_log.append(pose[2])
        contact_log.append(world.robot_in_collision())
        human = world.nearest("human")
        robot = world.nearest("robot")
        human_log.append(human[0])
        robot_log.append(robot[0])
        if world.goal_reached():
            outcome = "goal"
            break
        if out_of_arena(pose[:2], world.size):
            outcome = "left_arena"
            break
        if k == steps:
            break
        segments, circles = world.geometry()
        ranges = cast_scan(np.asarray(pose), segments, circles, arena.num_beams, arena.range_min, arena.range_max)
        ranges = apply_noise(ranges, arena.noise, noise_rng, arena.range_min, arena.range_max)
        sensed = Sensed(now=now, pose=compose(start, odom.pose), velocity=(odom.v, odom.w), ranges=ranges,
                        angles=angles, goal=world.goal,
                        human=human if human[0] < 10.0 else None, robot=robot if robot[0] < 10.0 else None)
        cmd = controller.act(sensed)
        if cmd.status == "no path":
            outcome = "no_path"
            break
        drive.command(cmd.v, cmd.w, now)
        v, w = drive.step(dt)
        world.advance(v, w, dt)
        odom.update(v, w, dt)
    return Trajectory(t=np.asarray(t_log), xy=np.asarray(xy_log), contact=np.asarray(contact_log),
                      human_clearance=np.asarray(human_log), robot_clearance=np.asarray(robot_log),
                      outcome=outcome, theta=np.asarray(theta_log))


# ---- the planner process ---------------------------------------------------------------------------
def status_key(namespace: str = "") -> str:
    """`[ns/]planner/status`: JSON {"episode", "status", "reason", "planner"} from a planner process,
    published when it is ready for an episode and when it gives up on one ("no path")."""
    return ros.ros_key("planner/status", namespace)


class PlannerNode:
    """A classic controller on the robot's topics, paced by the simulated clock (as `deploy.agent`).

    Inputs through the agent's `ObservationPacker` (scan, odom, marker goal tracked in the odom frame);
    the bridge's `sim/state` is read for two things only: the episode counter (a new run) and, at the
    first state of an episode, the initial pose: map <- odom = true pose (-) odometry pose at that
    instant, as an operator gives AMCL its initial pose. `nav` then asks `sim/snapshot` for the static
    obstacles (the pre-built map; the movers in the snapshot are ignored).
    """

    def __init__(self, config: Config, session, controller):
        from deploy.bridge.clock import ClockFollower
        from deploy.bridge.wire import RosWire
        from deploy.control.packer import ObservationPacker

        self.config = config
        self.session = session
        self.controller = controller
        a = config.arena
        self.topics = ros.topics(config.bridge.robot_namespace)
        self.status_key = status_key(config.bridge.robot_namespace)
        self.period_ns = int(round(a.dt * 1e9))
        self.packer = ObservationPacker(layout_for("static", a.num_beams), a.range_min, a.range_max,
                                        a.robot_radius, a.human_radius, a.other_robot_radius)
        self.angles = beam_angles(a.num_beams)
        self._lock = threading.Lock()
        self.rejected = 0
        self.state: dict | None = None  # latest sim/state
        self.episode: int | None = None  # the episode the controller is set up for
        self.map_from_odom: tuple[float, float, float] | None = None
        self.episode_start_ns = 0
        self.failed_episode: int | None = None
        self.steps = 0
        self.plan_ms: list[float] = []
        self.wire = RosWire(session)
        self.wire.advertise(self.topics.cmd_vel, ros.CMD_VEL_TYPES[config.bridge.cmd_vel_type])
        self.status_pub = session.declare_publisher(self.status_key, congestion_control=zenoh.CongestionControl.BLOCK)
        self.follower = ClockFollower(session, self.topics.clock)
        t = self.topics
        handlers = {
            t.scan: (ros.decode_scan, self.packer.on_scan),
            t.odom: (ros.decode_odometry, self.packer.on_odom),
            t.goal: (ros.decode_point, self.packer.on_goal),
            t.sim_state: (lambda b: json.loads(b.decode("utf-8")), self._on_state),
        }
        self._subs = [session.declare_subscriber(k, self._callback(k, *h)) for k, h in handlers.items()]

    def _callback(self, key, decode, apply):
        from deploy.control.packer import PackerError

        def on_sample(sample) -> None:  # decode and store only: no zenoh calls here
            try:
                msg = decode(sample.payload.to_bytes())
                with self._lock:
                    apply(msg)
            except (ros.RosDecodeError, PackerError, ValueError, UnicodeDecodeError, KeyError, TypeError) as e:
                self.rejected += 1
                if self.rejected <= 5 or self.rejected % 1000 == 0:
                    log.warning("rejected %s sample (%d so far): %s", key, self.rejected, e)
        return on_sample

    def _on_state(self, state: dict) -> None:
        if not isinstance(state, dict) or "episode" not in state:
            raise ValueError("sim/state without an episode")
        self.state = state

    def _status(self, status: str, reason: str = "") -> None:
        self.status_pub.put(json.dumps({"episode": self.episode, "status": status, "reason": reason,
                                        "planner": self.controller.name}))

    def _snapshot(self) -> dict | None:
        for reply in self.session.get(self.topics.sim_snapshot, timeout=5.0):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
        return None

    def _new_episode(self, state: dict) -> bool:
        """Set the controller up for the state's episode; False when the bridge gave no snapshot."""
        pose = tuple(float(v) for v in state["pose"])
        odom = tuple(float(v) for v in state["odom_pose"])
        # map <- odom such that compose(map_from_odom, odom) == pose
        th = pose[2] - odom[2]
        c, sn = math.cos(th), math.sin(th)
        self.map_from_odom = (pose[0] - (c * odom[0] - sn * odom[1]), pose[1] - (sn * odom[0] + c * odom[1]), th)
        scenario = Scenario(size=4.0, obstacles=[], movers=[], robot_pose=pose, goal=(0.0, 0.0))
        if isinstance(self.controller, NavController):
            snap = self._snapshot()
            if snap is None:
                return False
            scenario = Scenario.from_dict({"size": snap["size"], "obstacles": snap["obstacles"], "movers": [],
                                           "robot_pose": pose, "goal": [snap["goal"]["x"], snap["goal"]["y"]]})
        self.controller.start(scenario, pose)
        with self._lock:
            # Goal estimates of the last episode live in its odom frame: wait for a fresh marker.
            self.packer.goal_odom = None
        self.episode = int(state["episode"])
        self.episode_start_ns = int(state.get("time_ns", 0))
        self.failed_episode = None
        self._status("ready")
        log.info("episode %d: %s ready at (%.2f, %.2f, %.2f)", self.episode, self.controller.name, *pose)
        return True

    def publish(self, v: float, w: float, now_ns: int) -> None:
        self.wire.publish(self.topics.cmd_vel, ros.encode_cmd_vel(v, w, self.config.bridge.cmd_vel_type, now_ns),
                          now_ns)

    def step(self, now_ns: int) -> None:
        with self._lock:
            state = self.state
        if state is None:
            self.publish(0.0, 0.0, now_ns)
            return
        if self.episode != int(state["episode"]) and not self._new_episode(state):
            self.publish(0.0, 0.0, now_ns)
            return
        with self._lock:
            ready = self.packer.ready
            if ready:
                odom = self.packer.odom
                ranges = self.packer.ranges.copy()
                goal_odom = self.packer.goal_odom
        if not ready or self.failed_episode == self.episode:
            self.publish(0.0, 0.0, now_ns)
            return
        pose = compose(self.map_from_odom, (odom.x, odom.y, odom.theta))
        goal = compose(self.map_from_odom, (goal_odom[0], goal_odom[1], 0.0))[:2]
        sensed = Sensed(now=(now_ns - self.episode_start_ns) / 1e9, pose=pose, velocity=(odom.v, odom.w),
                        ranges=ranges, angles=self.angles, goal=goal)
        t0 = time.perf_counter()
        cmd = self.controller.act(sensed)
        self.plan_ms.append(1000.0 * (time.perf_counter() - t0))
        if cmd.status == "no path":
            self.failed_episode = self.episode
            self._status("no path", cmd.reason)
            log.warning("episode %d: no path (%s): stopping", self.episode, cmd.reason)
            self.publish(0.0, 0.0, now_ns)
            return
        self.publish(cmd.v, cmd.w, now_ns)
        self.steps += 1

    def run(self, stop: threading.Event, progress_every_s: float = 10.0) -> None:
        next_ns: int | None = None
        next_progress = time.monotonic() + progress_every_s
        while not stop.is_set():
            now = self.follower.wait_until(next_ns or 0, timeout_s=1.0)
            if now is None:
                current = self.follower.now_ns
                if current is not None and next_ns is not None and current < next_ns - 10 * self.period_ns:
                    next_ns = None  # the clock went back: the bridge restarted
                continue
            control_ns = -(-now // self.period_ns) * self.period_ns if next_ns is None else next_ns
            if now < control_ns:
                next_ns = control_ns
                continue
            if now >= control_ns + self.period_ns:  # behind: act on the current instant, skip stale ones
                control_ns = (now // self.period_ns) * self.period_ns
            next_ns = control_ns + self.period_ns
            self.step(control_ns)
            if time.monotonic() >= next_progress:
                next_progress = time.monotonic() + progress_every_s
                ms = np.asarray(self.plan_ms[-200:]) if self.plan_ms else np.zeros(1)
                log.info("t=%.1f s, episode %s, steps %d, plan %.1f ms median / %.1f ms max, rejected %d",
                         control_ns / 1e9, self.episode, self.steps, float(np.median(ms)), float(ms.max()),
                         self.rejected)

    def close(self) -> None:
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception as e:  # already gone at shutdown
                log.debug("undeclare: %s", e)
        self.follower.close()
        self.wire.close()
        self.status_pub.undeclare()


def build_parser() -> argparse.ArgumentParser:
    from common.cli import add_common_arguments

    parser = argparse.ArgumentParser(prog="python -m deploy.planner", conflict_handler="resolve",
                                     description="A classic planner (dwa or nav) driving the deploy bridge (or a "
                                                 "Turtlebot3 behind zenoh-bridge-ros2dds) over the agent's topics.")
    parser.add_argument("--kind", choices=CLASSIC_KINDS, required=True, help="dwa: DWA alone; nav: A* + DWA")
    add_common_arguments(parser)
    parser.add_argument("--namespace", dest="robot_namespace", metavar="NS", default=None,
                        help="robot namespace (bridge.robot_namespace)")
    parser.add_argument("--log-level", default="INFO", help="Python log level")
    return parser


def main(argv: list[str] | None = None) -> int:
    import dataclasses

    from common.cli import config_from_args
    from common.transport import install_signal_handlers, session_scope

    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s",
                        stream=sys.stderr)
    config = config_from_args(args)
    if args.robot_namespace is not None:
        config = dataclasses.replace(config, bridge=dataclasses.replace(config.bridge,
                                                                        robot_namespace=args.robot_namespace))
    config = with_robot_endpoint(config, listen=False)
    stop = threading.Event()
    install_signal_handlers(stop)
    with session_scope(config.zenoh) as session:
        node = PlannerNode(config, session, make_controller(args.kind, config))
        try:
            log.info("planner %s up: cmd_vel on %s, control period %.2f s of simulated time", args.kind,
                     node.topics.cmd_vel, config.arena.dt)
            node.run(stop)
        finally:
            node.publish(0.0, 0.0, node.follower.now_ns or 0)
            ms = np.asarray(node.plan_ms) if node.plan_ms else np.zeros(1)
            print(json.dumps({"planner": args.kind, "steps": node.steps, "rejected": node.rejected,
                              "plan_ms_median": float(np.median(ms)), "plan_ms_p99": float(np.percentile(ms, 99))}),
                  flush=True)
            node.close()
    return 0
