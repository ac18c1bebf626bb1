"""The bridge's core: a simulated Turtlebot3 Burger in an arena world, stepped tick by tick.

Its time (`deploy.bridge.clock.BridgeClock`) is the wall clock by default, as a real robot's
(no /clock; `time_factor` must be 1), or with `ros.use_sim_time` simulated time, published on
`clock` and paced at `time_factor`. One main loop owns the world (nothing else touches it). Each tick
of `tick_s` seconds (1 / odom_rate_hz, 0.05 s by default) it
1. drains the received velocity commands (Twist or TwistStamped, told apart by the payload; malformed
   ones are dropped and counted, and so are those computed for a control instant at or before the
   latest sim/reset, on the world before it), serves pending sim/reset and sim/snapshot requests
   (lock-stepped: sim/snapshot only),
2. runs the watchdog, the drive's acceleration limits and `ArenaWorld.advance`, the wheel odometry,
3. advances its time (on the wall clock: waits until the tick's time has passed), publishes odom and
   the /tf odom -> base_footprint with the odom's stamp (every tick), scan (every 1/scan_rate_hz),
   the marker and pose-estimation detections and sim/state (every 1/camera_rate_hz; both counted from
   the episode's first control instant, where the marker is never missed), and last (simulated time)
   the clock, so a follower woken by a clock value already has every sample stamped with it,
4. (simulated time) with `bridge.lockstep`, at a control instant, waits until the follower's command
   for it has arrived (`deploy.bridge.lockstep`) and serves the pending queries, sim/reset among them:
   a world is loaded only at an instant, so a run does not depend on when its reset arrived; then
   sleeps until the wall clock catches up with the time factor (0: no sleep, the follower's answers
   pace the clock).
Zenoh callbacks only append raw bytes to bounded inboxes; queries are served from worker threads
that hand them to the main loop and wait for the answer (`deploy.bridge.queries`). What is simulated
(drive, world, odometry, laser, camera) is `SimulatedRobot`; the bridge is its shell on zenoh.

At start it publishes the Burger's /tf_static (base_footprint -> base_link -> base_scan) once, on
a TRANSIENT_LOCAL publisher that serves it to late joiners (`deploy.bridge.wire`). Every ROS topic
is announced with a zenoh-bridge-ros2dds liveliness token of the QoS the real robot's node uses;
the cmd_vel subscriber with the configured type (auto: TwistStamped, the Jazzy bring-up's); both
types are accepted whatever it announces.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
import zenoh

from common.arena.observation import arena_layout
from common.arena.scenario import Scenario
from common.arena.world import ArenaWorld
from common.config import Config
from deploy.bridge.clock import NS_PER_S, BridgeClock, seconds_to_ns
from deploy.bridge.latency import CONTROL_ATTACHMENT, CommandLatency
from deploy.bridge.lockstep import Lockstep
from deploy.bridge.queries import JSON, KINDS, BridgeQueries
from deploy.bridge.requests import RequestError, RequestLimits, parse_reset, parse_snapshot
from deploy.bridge.robot import SimulatedRobot, scenario_seed
from deploy.bridge.wire import RosWire
from deploy.ros import graph
from deploy.ros import messages as ros

log = logging.getLogger("deploy.bridge")

CMD_VEL_INBOX = 64  # received commands kept between ticks; older ones are dropped (counted): only the latest matters


@dataclass
class BridgeCounters:
    ticks: int = 0
    commands: int = 0
    commands_dropped_backlog: int = 0  # superseded in the inbox before a tick read them
    malformed_cmd_vel: int = 0
    malformed_queries: int = 0  # sim/* requests refused (deploy.bridge.requests)
    stale_commands: int = 0  # computed for a control instant at or before the latest sim/reset: dropped
    collisions: int = 0  # collision events (not-colliding -> colliding), this episode
    episode: int = 0


class Bridge:
    """The simulated robot and its sensors, publishing and subscribing over one zenoh session.

    Args:
        config: the Config (`bridge` section: rates, limits, noise; `arena`: the world and laser).
        session: an open zenoh session (the caller closes it).
        rng: the generator of scenarios, sensor noise, odometry drift and dropouts.
        scenario: the first world; None = a generated one of `config.arena.stage`.
    """

    def __init__(self, config: Config, session: zenoh.Session, rng: np.random.Generator,
                 scenario: Scenario | None = None):
        self.config = config
        b = config.bridge
        self.bcfg = b
        self.arena = config.arena
        self.rng = rng
        self.topics = ros.topics(b.robot_namespace, b.ros2dds_namespace)
        self.cmd_vel_types_seen: set[str] = set()
        # accepted: both types; announced: the configured one (auto: TwistStamped, as Jazzy's bring-up)
        self.announced_cmd_vel = ros.announced_cmd_vel_type(config.ros.cmd_vel_type)
        self.layout = arena_layout(self.arena)
        self.tick_s = 1.0 / b.odom_rate_hz
        self.scan_every = max(1, round(b.odom_rate_hz / b.scan_rate_hz))
        self.camera_every = max(1, round(b.odom_rate_hz / b.camera_rate_hz))
        self.control_ticks = max(1, round(self.arena.dt / self.tick_s))  # ticks per control period
        self.clock = BridgeClock(b.time_factor, config.ros.use_sim_time)
        self.robot = SimulatedRobot(config, ArenaWorld(config, rng), rng, rng)
        self._noise_key = int(rng.integers(0, 2**63 - 1))  # with a scenario's content: its noise's seed
        self._reset_ns = -1  # the simulated time of the latest sim/reset
        self.world, self.drive, self.odometry = self.robot.world, self.robot.drive, self.robot.odometry
        self.counters = BridgeCounters()
        self.last_ranges: np.ndarray | None = None  # the last published scan, as the simulator computed it
        self.latency = CommandLatency(seconds_to_ns(self.arena.dt))
        self.lockstep = Lockstep(seconds_to_ns(self.arena.dt), b.lockstep_timeout_s) if b.lockstep else None
        self._inbox: deque = deque(maxlen=CMD_VEL_INBOX)
        self._inbox_lock = threading.Lock()
        self.session = session
        self.wire = RosWire(session)
        self._load(scenario if scenario is not None else self._generate(None))

        t = self.topics
        # QoS as the real robot's nodes declare them: the LDS driver's SensorDataQoS, turtlebot3_node's
        # KeepLast(10), tf2's broadcasters, rclcpp's ClockQoS
        for key, msgtype, qos in ((t.scan, ros.LASER_SCAN, graph.SENSOR_DATA_QOS),
                                  (t.odom, ros.ODOMETRY, graph.DEFAULT_QOS),
                                  (t.tf, ros.TF_MESSAGE, graph.TF_QOS),
                                  (t.tf_static, ros.TF_MESSAGE, graph.TF_STATIC_QOS),
                                  (t.goal, ros.POINT_STAMPED, graph.DEFAULT_QOS),
                                  (t.humans, ros.POSE_ARRAY, graph.DEFAULT_QOS),
                                  (t.robots, ros.POSE_ARRAY, graph.DEFAULT_QOS)):
            self.wire.advertise(key, msgtype, qos=qos)
        if self.clock.use_sim_time:  # a simulator publishes its clock; a real robot none
            self.wire.advertise(t.clock, ros.CLOCK, qos=graph.CLOCK_QOS)
        self.wire.advertise(t.sim_state, "json", JSON, qos=None)
        self._cmd_sub = session.declare_subscriber(t.cmd_vel, self._on_cmd_vel)
        self.wire.subscribes(t.cmd_vel, self.announced_cmd_vel)
        now = self.clock.now_ns
        self.wire.publish(t.tf_static, ros.encode_tf(ros.burger_static_transforms(now, self.arena.laser_offset_x)), now)
        self.request_limits = RequestLimits.from_config(b)
        self.queries = BridgeQueries(session, t.sim_reset, t.sim_snapshot, b.max_request_bytes)

    # ---- world ------------------------------------------------------------------------------
    def _generate(self, seed: int | None) -> Scenario:
        from common.arena.scenario import generate_scenario

        rng = self.rng if seed is None else np.random.default_rng(seed)
        return generate_scenario(self.config, rng)

    def _load(self, scenario: Scenario) -> None:
        self.robot.load(scenario, scenario_seed(self._noise_key, scenario))
        self.counters.collisions = 0
        self.counters.episode += 1
        self.episode_start_ns = self.clock.now_ns
        # the sensors' phase counts from the first control instant after the load (`tick`)
        self._phase_tick = (self.counters.ticks // self.control_ticks + 1) * self.control_ticks
        self.goal_reached_at_ns: int | None = None
        self.min_clearance = {"human": math.inf, "robot": math.inf}
        self._nearest: tuple[int | None, dict] = (None, {})  # (time [ns], nearest of each kind then), per tick
        self._was_colliding = self.world.robot_in_collision()
        log.info("episode %d: robot at (%.2f, %.2f, %.2f), goal at (%.2f, %.2f), %d obstacles, %d movers",
                 self.counters.episode, *self.world.robot_pose, *self.world.goal, len(scenario.obstacles),
                 len(scenario.movers))

    # ---- zenoh callbacks and queries (never touch the world) --------------------------------
    def _on_cmd_vel(self, sample: zenoh.Sample) -> None:
        attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
        with self._inbox_lock:
            if len(self._inbox) == self._inbox.maxlen:
                self.counters.commands_dropped_backlog += 1
            self._inbox.append((sample.payload.to_bytes(), attachment, time.monotonic()))
        if self.lockstep is not None:
            self.lockstep.command_received(attachment)

    def _handle_request(self, kind: str, payload: bytes) -> tuple[bool, dict]:
        """Answer one checked sim/* request (deploy.bridge.requests); a refused one leaves the world unchanged."""
        try:
            if kind == "snapshot":
                parse_snapshot(payload, self.request_limits)
                return True, self.world.snapshot()
            request = parse_reset(payload, self.request_limits)
        except RequestError as e:
            self.counters.malformed_queries += 1
            if self.counters.malformed_queries <= 10 or self.counters.malformed_queries % 1000 == 0:
                log.warning("sim/%s refused (%d so far): %s", kind, self.counters.malformed_queries, e)
            return False, {"ok": False, "error": str(e)}
        scenario = request.scenario if request.scenario is not None else self._generate(request.seed)
        self._load(scenario)
        self._reset_ns = self.clock.now_ns
        return True, {"ok": True, "episode": self.counters.episode, "time_ns": self.clock.now_ns,
                      "scenario": scenario.to_dict()}

    # ---- the loop ---------------------------------------------------------------------------
    def run(self, stop: threading.Event, duration_s: float | None = None, progress_every_s: float = 5.0) -> None:
        """Tick until `stop` is set (or `duration_s` seconds of the bridge's time have passed)."""
        wall_start = time.monotonic()
        next_progress = wall_start + progress_every_s
        try:
            while not stop.is_set():
                self.tick()
                if self.lockstep is not None and self.lockstep.is_instant(self.clock.now_ns):
                    self._lockstep_wait(stop)
                if duration_s is not None and self.clock.elapsed_s >= duration_s:
                    break
                now = time.monotonic()
                if now >= next_progress:
                    next_progress = now + progress_every_s
                    log.info(self.progress_line(now - wall_start))
                self.clock.pace()
        finally:
            self.queries.stop()
            log.info("stopped: %s", self.progress_line(time.monotonic() - wall_start))

    def _lockstep_wait(self, stop: threading.Event) -> None:
        """At a control instant: until the follower's command for it came (serving queries meanwhile,
        and once more after it came: resets wait for an instant, see `tick`)."""
        now = self.clock.now_ns
        answered = self.lockstep.wait(now, lambda: self.queries.serve_pending(self._handle_request),
                                      lambda: self.wire.publish(self.topics.clock, ros.encode_clock(now), now), stop)
        self.queries.serve_pending(self._handle_request)
        if answered:
            return
        n = self.lockstep.timeouts
        if not stop.is_set() and (n <= 10 or n % 1000 == 0):
            log.warning("lock-step: no command for t=%.2f s within %.1f s of wall time, stepping on (%d so far, "
                        "episode %d)", self.clock.now_s, self.lockstep.timeout_s, n, self.counters.episode)

    def tick(self) -> None:
        b = self.bcfg
        self._drain_commands()
        # Lock-stepped, a world is loaded only at a control instant (`_lockstep_wait`): where a reset lands
        # among the ticks would otherwise depend on when it arrived, and so would the run
        self.queries.serve_pending(self._handle_request, ("snapshot",) if self.lockstep is not None else KINDS)

        dt = self.tick_s
        t_before = self.clock.now_s
        if self.drive.watchdog_expired(t_before):
            log.warning("watchdog: no cmd_vel for %.2f s of simulated time, stopping the robot", b.watchdog_s)
        colliding = self.robot.step(dt)
        if colliding and not self._was_colliding:
            self.counters.collisions += 1
            log.info("collision %d at t=%.2f s (robot at %.2f, %.2f)", self.counters.collisions,
                     self.clock.now_s + dt, *self.world.robot_pose[:2])
        self._was_colliding = colliding
        now = self.clock.tick(dt)
        self.counters.ticks += 1
        if self.goal_reached_at_ns is None and self.world.goal_reached():
            self.goal_reached_at_ns = now
            log.info("goal reached (true position) at t=%.2f s, episode time %.2f s", now / NS_PER_S,
                     (now - self.episode_start_ns) / NS_PER_S)
        self._nearest = (now, {kind: self.world.nearest(kind) for kind in ("human", "robot")})
        for kind, (clearance, _) in self._nearest[1].items():
            self.min_clearance[kind] = min(self.min_clearance[kind], clearance)

        # Each sensor's frames are counted from the episode's first control instant, the first at it: what
        # a follower has seen at each instant of a run does not depend on when the run began
        tick = self.counters.ticks - self._phase_tick
        t = self.topics
        if tick % self.scan_every == 0:
            self._publish_scan(now)
        self.wire.publish(t.odom, ros.encode_odometry(self.odometry.pose, (self.odometry.v, self.odometry.w), now),
                          now)
        self.wire.publish(t.tf, ros.encode_tf([ros.planar_transform(ros.ODOM_FRAME, ros.BASE_FRAME,
                                                                    *self.odometry.pose, now)]), now)
        if tick % self.camera_every == 0:
            self._publish_camera(now, first=tick == 0)
            self.wire.publish(t.sim_state, ros.encode_json(self.state(now)), now)
        if self.clock.use_sim_time:
            self.wire.publish(t.clock, ros.encode_clock(now), now)

    def _drain_commands(self) -> None:
        with self._inbox_lock:
            pending = list(self._inbox)
            self._inbox.clear()
        now_s = self.clock.now_s
        for payload, attachment, wall in pending:
            if self._computed_before_reset(attachment):
                self.counters.stale_commands += 1
                continue
            try:
                cmd = ros.decode_any_cmd_vel(payload)
            except ros.RosDecodeError as e:
                self.counters.malformed_cmd_vel += 1
                if self.counters.malformed_cmd_vel <= 10 or self.counters.malformed_cmd_vel % 1000 == 0:
                    log.warning("dropped malformed cmd_vel (%d so far): %s", self.counters.malformed_cmd_vel, e)
                continue
            msgtype = ros.TWIST if cmd.stamp_ns is None else ros.TWIST_STAMPED
            if msgtype not in self.cmd_vel_types_seen:
                self.cmd_vel_types_seen.add(msgtype)
                log.info("cmd_vel: receiving %s", msgtype)
            was_stopped = self.drive.stopped_by_watchdog
            v, w = self.drive.command(cmd.v, cmd.w, now_s)
            self.counters.commands += 1
            if self.drive.last_clamped and self.drive.clamped <= 10:
                log.info("cmd_vel (%.3f, %.3f) outside the limits, clamped to (%.3f, %.3f)", cmd.v, cmd.w, v, w)
            if was_stopped:
                log.info("cmd_vel resumed at t=%.2f s: driving again", now_s)
            self.wire.received(self.topics.cmd_vel, msgtype, payload, self.clock.now_ns)
            self.latency.command_received(attachment, wall, self.clock.now_ns)

    def _computed_before_reset(self, attachment: bytes | None) -> bool:
        """Whether a command names a control instant at or before the latest sim/reset (simulated time):
        it was computed on the world before, and would drive the new one on it."""
        if self._reset_ns < 0 or not self.clock.use_sim_time:
            return False
        if attachment is None or len(attachment) != CONTROL_ATTACHMENT.size:
            return False
        control_ns, _ = CONTROL_ATTACHMENT.unpack(attachment)
        return control_ns <= self._reset_ns

    def _publish_scan(self, now: int) -> None:
        a = self.arena
        ranges = self.last_ranges = self.robot.scan()
        self.wire.publish(self.topics.scan, ros.encode_scan(ranges, now, a.range_min, a.range_max,
                                                            1.0 / self.bcfg.scan_rate_hz), now)
        self.latency.scan_published(now, time.monotonic())

    def _publish_camera(self, now: int, first: bool = False) -> None:
        """The top-down camera's marker detection and the pose-estimation module's detections; an episode's
        `first` frame never misses the marker, so no follower starts a world on the last world's goal."""
        goal, humans, robots = self.robot.camera(marker_dropout=not first)
        if goal is not None:
            self.wire.publish(self.topics.goal, ros.encode_point(*goal, now), now)
        self.wire.publish(self.topics.humans, ros.encode_pose_array(humans, now), now)
        self.wire.publish(self.topics.robots, ros.encode_pose_array(robots, now), now)

    # ---- reporting --------------------------------------------------------------------------
    def state(self, now: int) -> dict:
        """The true world state and episode outcome (published on sim/state)."""
        x, y, theta = self.world.robot_pose
        gd, _ = self.world.goal_distance_angle()
        at, nearest = self._nearest
        if at != now:  # not this tick's (the world was reset or stepped since)
            nearest = {kind: self.world.nearest(kind) for kind in ("human", "robot")}
        human, robot = nearest["human"], nearest["robot"]
        c = self.counters
        return {
            "time_ns": now,
            "episode": c.episode,
            "episode_time_s": (now - self.episode_start_ns) / NS_PER_S,
            "stage": self.arena.stage,
            "layout": self.layout.to_dict(),
            "pose": [x, y, theta],
            "velocity": [self.drive.v, self.drive.w],
            "odom_pose": list(self.odometry.pose),
            "goal": list(self.world.goal),
            "goal_distance": gd,
            "goal_reached": self.goal_reached_at_ns is not None,
            "goal_reached_time_ns": self.goal_reached_at_ns,
            "in_collision": self.world.robot_in_collision(),
            "contact": self.world.contact(),  # who hit whom now (a name of physics.CONTACTS)
            "collisions": c.collisions,
            "human_clearance": human[0],
            "robot_clearance": robot[0],
            "movers": self.world.movers(),  # class, radius, position, velocity (the metrics read people)
            "min_human_clearance": _finite_or_none(self.min_clearance["human"]),
            "min_robot_clearance": _finite_or_none(self.min_clearance["robot"]),
            "commands": c.commands,
            "stale_commands": c.stale_commands,
            "clamped_commands": self.drive.clamped,
            "malformed_cmd_vel": c.malformed_cmd_vel,
            "malformed_queries": c.malformed_queries + self.queries.oversized,
            "failed_queries": self.queries.handler_errors,
            "cmd_vel_backlog_dropped": c.commands_dropped_backlog,
            "last_command_time_ns": (None if self.drive.last_command_s is None
                                     else seconds_to_ns(self.drive.last_command_s)),
            "watchdog_stops": self.drive.watchdog_stops,
            "stopped_by_watchdog": self.drive.stopped_by_watchdog,
            "late_commands": self.latency.late_commands,
            "clock_overruns": self.clock.overruns,
            "lockstep_timeouts": self.lockstep.timeouts if self.lockstep is not None else 0,
        }

    def progress_line(self, wall_s: float) -> str:
        c = self.counters
        x, y, theta = self.world.robot_pose
        lat = self.latency.summary()
        lat_text = ""
        if lat["count"]:
            lat_text = f", scan->cmd_vel median {lat['median_ms']:.1f} ms p99 {lat['p99_ms']:.1f} ms"
        elapsed = self.clock.elapsed_s
        return (f"t={elapsed:.1f} s {'sim' if self.clock.use_sim_time else 'wall'} "
                f"({elapsed / max(wall_s, 1e-9):.1f}x wall), "
                f"episode {c.episode}, robot ({x:.2f}, {y:.2f}, {theta:.2f}), "
                f"v={self.drive.v:.2f} w={self.drive.w:.2f}, "
                f"cmds {c.commands} (clamped {self.drive.clamped}, malformed {c.malformed_cmd_vel}, "
                f"late {self.latency.late_commands}), watchdog stops {self.drive.watchdog_stops}, "
                f"collisions {c.collisions}, "
                f"overruns {self.clock.overruns}{lat_text}")

    def close(self) -> None:
        """Undeclare everything (the caller closes the session)."""
        self.queries.close()
        try:
            self._cmd_sub.undeclare()
        except Exception as e:
            log.debug("undeclare: %s", e)
        self.wire.close()


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None
