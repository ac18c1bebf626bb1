"""`python -m deploy.planner --kind dwa|nav`: a classic planner driving the robot over the agent's topics.

The planner process drives the bridge (or a Turtlebot3 behind zenoh-bridge-ros2dds) through the
same zenoh topics as `python -m deploy.agent` (scan, odom, marker/goal in; cmd_vel out), paced by its
ROS clock (the wall clock, or with `--use-sim-time` the simulated one) in the same control loop
(`deploy.control.node`), sending cmd_vel of the type the robot wants (`deploy.control.cmd_vel`).
`make_controller` builds any controller by name: `dwa`, `nav`, or a model file path.
"""

from __future__ import annotations

import argparse
import json
import logging
import threading
import time

import numpy as np
import zenoh

from common.arena.observation import layout_for
from common.arena.scenario import Scenario
from common.config import Config
from common.geometry import point_to_world_frame
from common.transport import in_arrival_order, session_scope, undeclare
from deploy.baselines.controllers import CLASSIC_KINDS, DwaController, NavController
from deploy.baselines.dwa import beam_angles
from deploy.bridge.clock import make_clock
from deploy.bridge.latency import CONTROL_ATTACHMENT
from deploy.bridge.wire import RosWire
from deploy.cli import robot_parser, start_robot_process
from deploy.control.cmd_vel import resolve_cmd_vel_type
from deploy.control.controller import Controller, Sensed, compose
from deploy.control.model import ModelController
from deploy.control.node import ControlInstants, run_paced
from deploy.control.packer import ObservationPacker, PackerError
from deploy.ros import messages as ros

log = logging.getLogger("deploy.planner")


def make_controller(planner: str, config: Config) -> Controller:
    """`dwa`, `nav`, or a model file path."""
    if planner == "dwa":
        return DwaController(config)
    if planner == "nav":
        return NavController(config)
    return ModelController(config, planner)


def status_key(namespace: str = "") -> str:
    """`[ns/]planner/status`: JSON {"episode", "status", "reason", "planner"} from a planner process,
    published when it is ready for an episode and when it gives up on one ("no path")."""
    return ros.ros_key("planner/status", namespace)



def static_scenario(snap: dict, pose: tuple[float, float, float]) -> Scenario:
    """The static world of a bridge's `sim/snapshot` (walls, obstacles, goal; no movers) with the robot at
    `pose`: the navigation stack's pre-built map is made from it."""
    static = {"size": snap["size"], "obstacles": snap["obstacles"], "movers": [], "robot_pose": pose,
              "goal": [snap["goal"]["x"], snap["goal"]["y"]]}
    if snap.get("world", "arena") != "arena":  # a corridor, rooms, a map: their own walls
        static.update(world=snap["world"], walls=snap["walls"])
    return Scenario.from_dict(static)

class PlannerNode:
    """A classic controller on the robot's topics, paced by its ROS clock (as `deploy.agent`).

    Inputs through the agent's `ObservationPacker` (scan, odom, marker goal tracked in the odom frame);
    the bridge's `sim/state` is read for two things only: the episode counter (a new run) and, at the
    first state of an episode, the initial pose: map <- odom = true pose (-) odometry pose at that
    instant, as an operator gives AMCL its initial pose. `nav` then asks `sim/snapshot` for the static
    obstacles (the pre-built map; the movers in the snapshot are ignored).
    """

    def __init__(self, config: Config, session, controller, cmd_vel_type: str):
        self.config = config
        self.cmd_vel_type = cmd_vel_type  # "Twist" or "TwistStamped" (deploy.control.cmd_vel)
        self.session = session
        self.controller = controller
        a = config.arena
        self.topics = ros.topics(config.bridge.robot_namespace, config.bridge.ros2dds_namespace)
        self.status_key = status_key(config.bridge.robot_namespace)
        self.period_ns = int(round(a.dt * 1e9))
        self.packer = ObservationPacker.for_arena(layout_for("static", a.num_beams), a)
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
        self.wire.advertise(self.topics.cmd_vel, ros.CMD_VEL_TYPES[cmd_vel_type])
        self.status_pub = session.declare_publisher(self.status_key, congestion_control=zenoh.CongestionControl.BLOCK)
        self.clock = make_clock(session, config.ros.use_sim_time, self.topics.clock)
        t = self.topics
        handlers = {
            t.scan: (ros.decode_scan, self.packer.on_scan),
            t.odom: (ros.decode_odometry, self.packer.on_odom),
            t.goal: (ros.decode_point, self.packer.on_goal),
            t.sim_state: (ros.decode_json, self._on_state),
        }
        self._subs = [session.declare_subscriber(k, in_arrival_order(self._callback(k, *h)))
                      for k, h in handlers.items()]

    def _callback(self, key, decode, apply):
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
        # map <- odom such that compose(map_from_odom, odom) == pose: the odometry position turned by the
        # frames' angle, subtracted from the true position
        th = pose[2] - odom[2]
        rx, ry = point_to_world_frame((0.0, 0.0, th), odom[:2])
        self.map_from_odom = (pose[0] - rx, pose[1] - ry, th)
        scenario = Scenario(size=4.0, obstacles=[], movers=[], robot_pose=pose, goal=(0.0, 0.0))
        if isinstance(self.controller, NavController):
            snap = self._snapshot()
            if snap is None:
                return False
            scenario = static_scenario(snap, pose)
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
        """cmd_vel for control instant `now_ns`, with the agent's attachment (the instant and the scan's
        stamp): the bridge measures the latency, counts late commands and lock-steps on it."""
        with self._lock:
            scan_ns = self.packer.scan_stamp_ns or 0
        self.wire.publish(self.topics.cmd_vel, ros.encode_cmd_vel(v, w, self.cmd_vel_type, now_ns),
                          now_ns, attachment=CONTROL_ATTACHMENT.pack(now_ns, scan_ns))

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
        """Control until stopped, paced by the node's ROS clock (`deploy.control.node`)."""
        next_progress = time.monotonic() + progress_every_s

        def step(control_ns: int) -> None:
            nonlocal next_progress
            self.step(control_ns)
            if time.monotonic() >= next_progress:
                next_progress = time.monotonic() + progress_every_s
                ms = np.asarray(self.plan_ms[-200:]) if self.plan_ms else np.zeros(1)
                log.info("t=%.1f s, episode %s, steps %d, plan %.1f ms median / %.1f ms max, rejected %d",
                         control_ns / 1e9, self.episode, self.steps, float(np.median(ms)), float(ms.max()),
                         self.rejected)

        run_paced(self.clock, ControlInstants(self.period_ns), step, stop)

    def close(self) -> None:
        undeclare(*self._subs)
        self.clock.close()
        self.wire.close()
        undeclare(self.status_pub)


def build_parser() -> argparse.ArgumentParser:
    parser = robot_parser("python -m deploy.planner",
                          "A classic planner (dwa or nav) driving the deploy bridge (or a Turtlebot3 behind "
                          "zenoh-bridge-ros2dds) over the agent's topics.")
    parser.add_argument("--kind", choices=CLASSIC_KINDS, required=True, help="dwa: DWA alone; nav: A* + DWA")
    return parser


def main(argv: list[str] | None = None) -> int:
    args, config, stop = start_robot_process(build_parser(), argv, listen=False)
    with session_scope(config.zenoh) as session:
        cmd_vel_key = ros.topics(config.bridge.robot_namespace, config.bridge.ros2dds_namespace).cmd_vel
        cmd_vel_type = resolve_cmd_vel_type(session, cmd_vel_key, config.ros.cmd_vel_type,
                                            config.ros.cmd_vel_discovery_s)
        node = PlannerNode(config, session, make_controller(args.kind, config), cmd_vel_type)
        try:
            log.info("planner %s up: cmd_vel on %s, control period %.2f s of %s", args.kind,
                     node.topics.cmd_vel, config.arena.dt, node.clock.name)
            node.run(stop)
        finally:
            node.publish(0.0, 0.0, node.clock.now_ns or 0)
            ms = np.asarray(node.plan_ms) if node.plan_ms else np.zeros(1)
            print(json.dumps({"planner": args.kind, "steps": node.steps, "rejected": node.rejected,
                              "plan_ms_median": float(np.median(ms)), "plan_ms_p99": float(np.percentile(ms, 99))}),
                  flush=True)
            node.close()
    return 0
