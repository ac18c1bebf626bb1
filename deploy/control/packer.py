"""The observation packer: ROS messages in, the model's observation vector out.

As in the paper's deployment, the network's inputs come from several sources:
- the laser scan (sensor_msgs/LaserScan) of any beam count and angle range, resampled by angle onto
  the layout's beams, its readings read as REP 117 and the drivers mean them: 0.0, inf, NaN and
  anything outside the scan's own range_min/range_max are no return and read range_max, never an
  obstacle; -inf (too close) reads range_min; returns are clipped to [range_min, range_max]
  (`deploy/control/scan.py`, `common/arena/readings.py`);
- the goal, from one of two sources: a goal pose (PoseStamped, RViz2's "2D Goal Pose" and Nav2's
  `goal_pose`) in any frame the tf tree resolves to the odometry's frame, or the top-down camera's
  marker detection (PointStamped in the robot frame, the simulated bridge's `marker/goal`). A goal
  pose wins: once one has arrived, marker detections are ignored (counted in `markers_ignored`; the
  simulated camera publishes at 10 Hz and would otherwise overwrite a goal given by hand at once).
  Either is stored in the odom frame and re-projected into the robot frame with the latest odometry
  pose, so the goal stays up to date between marker detections (they drop out) and a goal pose,
  sent once, is tracked as the robot drives;
- the nearest humans and other robots from the pose-estimation module (PoseArray per class,
  robot frame), turned into (clearance, angle) with clearance = distance minus both radii; nothing
  detected (or a detection older than `detection_timeout_s`) reads NO_DETECTION_DISTANCE, 0.

The motion inputs (issue 19; `common/arena/observation.py`'s table) come from the same functions the
simulator's kernel calls: the layout's nearest movers from `detection.nearest_detections`, their
velocities from `detection.track_velocities`, run once per new detection message of a class (a frame)
with the odometry pose and the stamps' interval (a stale class is an empty frame: its movers start
untracked again), and the past scans' differences from the `layout.history` scans before the latest.
The memory advances per sensor frame (a new scan, a new detection message), as in training, where each
step brings one of each; the packer's first frames have no past (as an episode's first observation:
differences 0, nothing tracked). Deployed inputs are training's when laser and camera publish once per
control step; the bridge's 10 Hz camera does, its 5 Hz laser (the LDS-01's) does not: against a 10 Hz
control its past scans are twice as old as in training (still past scans, never the current one again).

The vector itself is built by `ObservationLayout.pack`, the same function training uses. `pack`
is the entry for values sensed elsewhere (the evaluation's direct mode: ranges, goal and nearest
movers from the simulated robot), with the same checks and clean-up of the ranges; it packs the
paper's layouts only (the motion inputs need the detections themselves and a history).
Bad input raises `PackerError` (the caller counts and logs it); the packer state is then unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from common.arena.detection import nearest_detections, track_velocities
from common.arena.observation import ObservationLayout
from common.arena.readings import observed_ranges
from common.config import ArenaConfig
from common.geometry import point_to_world_frame, range_and_bearing
from deploy.control.scan import ScanResampler
from deploy.ros import messages as ros

MARKER, GOAL_POSE = "marker", "goal_pose"  # the goal's sources
FrameLookup = Callable[[str, str], tuple[float, float, float]]  # (target, source) -> source's pose in target


class PackerError(ValueError):
    """A message the packer cannot use (wrong beam count, wrong frame, ...); says why."""


class ObservationPacker:
    """Keeps the latest sensor state of one robot and packs observations in the model's layout."""

    def __init__(self, layout: ObservationLayout, range_min: float, range_max: float, robot_radius: float,
                 human_radius: float, other_robot_radius: float, detection_timeout_s: float = 1.0,
                 frame_prefix: str = "", velocity_gate_speed: float = ArenaConfig.velocity_gate_speed,
                 velocity_smoothing: float = ArenaConfig.velocity_smoothing):
        self.layout = layout
        self.frame_prefix = frame_prefix  # a namespaced robot's frames: tb3_0/base_footprint (ros.frame_matches)
        self.range_min = range_min
        self.range_max = range_max
        self.resampler = ScanResampler(layout.num_beams, range_min, range_max)
        self.robot_radius = robot_radius
        self.radius = {"human": human_radius, "robot": other_robot_radius}
        self.detection_timeout_ns = int(detection_timeout_s * 1e9)
        self.ranges: np.ndarray | None = None
        self.scan_stamp_ns: int | None = None
        self.odom: ros.Odom | None = None
        self.goal_odom: tuple[float, float] | None = None  # goal position in the odom frame
        self.marker_distance: float | None = None  # the goal distance the camera saw last (None: a goal pose)
        self.goal_source: str | None = None  # MARKER or GOAL_POSE: where the current goal came from
        self.goal_poses = 0  # goal poses accepted: a new one is a new goal
        self.markers_ignored = 0  # marker detections after a goal pose (it wins)
        self.detections: dict[str, tuple[int, np.ndarray]] = {}  # class -> (stamp, (N, 2) robot frame)
        self.velocity_gate_speed = velocity_gate_speed
        self.velocity_smoothing = velocity_smoothing
        # class -> (frame stamp, previous frame for track_velocities, this frame's (velocity, tracked))
        self.tracks: dict[str, tuple[int, tuple[np.ndarray, ...], tuple[np.ndarray, np.ndarray]]] = {}
        self.past_ranges: np.ndarray | None = None  # (H, B): the scans before the latest, the last first

    @classmethod
    def for_arena(cls, layout: ObservationLayout, arena: ArenaConfig, frame_prefix: str = "") -> ObservationPacker:
        """A packer with the arena's laser limits and body radii."""
        return cls(layout, arena.range_min, arena.range_max, arena.robot_radius, arena.human_radius,
                   arena.other_robot_radius, frame_prefix=frame_prefix, velocity_gate_speed=arena.velocity_gate_speed,
                   velocity_smoothing=arena.velocity_smoothing)

    # ---- inputs ---------------------------------------------------------------------------
    def on_scan(self, scan: ros.Scan) -> None:
        """A LaserScan of any geometry: resampled onto the layout's beams (`deploy/control/scan.py`)."""
        ranges = self.resampler(scan)
        if self.layout.history and self.ranges is not None:  # the scan it replaces is the last past one
            past = self.past_ranges if self.past_ranges is not None else np.repeat(
                self.ranges[None], self.layout.history, axis=0)
            self.past_ranges = np.concatenate((self.ranges[None], past[:-1])).astype(np.float32)
        self.ranges = ranges
        self.scan_stamp_ns = scan.stamp_ns

    def _clean_ranges(self, ranges: np.ndarray) -> np.ndarray:
        """Ranges already in the layout's geometry, read as a scan with the model's own limits would be."""
        return observed_ranges(ranges, self.range_min, self.range_max, self.range_min, self.range_max)

    def on_odom(self, odom: ros.Odom) -> None:
        self.odom = odom

    def on_goal(self, point: ros.Point) -> None:
        """A marker detection: the goal position relative to the robot (base frame); ignored (counted)
        once a goal pose has arrived."""
        if not ros.is_robot_frame(point.frame_id, self.frame_prefix):
            raise PackerError(f"goal marker in frame {point.frame_id!r}, expected {ros.BASE_FRAME!r}")
        if self.goal_source == GOAL_POSE:
            self.markers_ignored += 1
            return
        if self.odom is None:
            raise PackerError("goal marker before any odometry: cannot anchor it yet")
        self.goal_odom = point_to_world_frame((self.odom.x, self.odom.y, self.odom.theta), (point.x, point.y))
        self.marker_distance = math.hypot(point.x, point.y)
        self.goal_source = MARKER

    def on_goal_pose(self, goal: ros.Pose, lookup: FrameLookup) -> None:
        """A goal pose in any frame: the odom frame itself, the robot's base frame (then relative to the
        latest odometry pose, as a marker), or one `lookup(odom frame, goal frame)` resolves (the agent's tf
        tree; it raises LookupError when it cannot). Only the position counts: the policy has no goal heading.
        A goal in the odom frame needs no odometry yet (one sent at once, before the robot's first odometry,
        is kept); any other frame is anchored through the odometry's frame, so it does."""
        frame = goal.frame_id
        odom_frame = self.odom.frame_id if self.odom is not None else ros.ODOM_FRAME
        if ros.frame_matches(frame, odom_frame) or ros.frame_matches(frame, ros.ODOM_FRAME, self.frame_prefix):
            origin = (0.0, 0.0, 0.0)
        elif self.odom is None:
            raise PackerError(f"goal_pose in frame {frame!r} before any odometry: cannot anchor it yet")
        elif ros.is_robot_frame(frame, self.frame_prefix):
            origin = (self.odom.x, self.odom.y, self.odom.theta)
        else:
            try:
                origin = lookup(self.odom.frame_id, frame)
            except LookupError as e:
                raise PackerError(f"goal_pose in frame {frame!r}, which tf does not resolve to "
                                  f"{self.odom.frame_id!r}: {e}") from None
        self.goal_odom = point_to_world_frame(origin, (goal.x, goal.y))
        self.marker_distance = None
        self.goal_source = GOAL_POSE
        self.goal_poses += 1


    def on_detections(self, cls: str, points: ros.Points) -> None:
        """Pose-estimation detections of one class ("human" or "robot") in the robot frame."""
        if cls not in self.radius:
            raise PackerError(f"unknown detection class {cls!r}")
        if not ros.is_robot_frame(points.frame_id, self.frame_prefix):
            raise PackerError(f"{cls} detections in frame {points.frame_id!r}, expected {ros.BASE_FRAME!r}")
        self.detections[cls] = (points.stamp_ns, points.xy)

    # ---- outputs --------------------------------------------------------------------------
    @property
    def ready(self) -> bool:
        return self.ranges is not None and self.odom is not None and self.goal_odom is not None

    def missing(self) -> list[str]:
        """The inputs an observation still needs: of "scan", "odom", "goal"."""
        return [n for n, v in (("scan", self.ranges), ("odom", self.odom), ("goal", self.goal_odom)) if v is None]

    def arrival_distance(self) -> float:
        """The distance that decides "goal reached": the marker's own reading for a marker goal (what the
        camera sees), the odometry-tracked distance for a goal pose (nothing else measures it)."""
        if self.goal_source == MARKER and self.marker_distance is not None:
            return self.marker_distance
        return self.goal_relative()[0]

    def goal_relative(self) -> tuple[float, float]:
        """(distance, angle relative to the heading) of the goal, from the odometry-tracked estimate."""
        if self.goal_odom is None or self.odom is None:
            raise PackerError("no goal estimate yet")
        pose = np.array([[self.odom.x, self.odom.y, self.odom.theta]], dtype=np.float64)
        distance, angle = range_and_bearing(pose, np.array([self.goal_odom], dtype=np.float64))
        return float(distance[0]), float(angle[0])

    def nearest(self, cls: str, now_ns: int) -> tuple[float, float] | None:
        """(clearance, angle) of the nearest detection of a class, None if nothing (recent) seen."""
        stamp, xy = self._frame(cls, now_ns)
        if stamp is None or len(xy) == 0:
            return None
        row = nearest_detections(xy, np.full(len(xy), self.radius[cls]), self.robot_radius, np.zeros((len(xy), 2)),
                                 np.zeros(len(xy), dtype=bool), 1)[0]
        return float(row[0]), float(row[1])

    def detected(self, cls: str, now_ns: int) -> np.ndarray:
        """The layout's table of a class's nearest detections (`detection.nearest_detections`), their
        velocities tracked where the layout has them (a new frame advances the track: module docstring)."""
        stamp, xy = self._frame(cls, now_ns)
        velocity, tracked = np.zeros((len(xy), 2)), np.zeros(len(xy), dtype=bool)
        if self.layout.velocities:
            velocity, tracked = self._track(cls, stamp, xy)
        return nearest_detections(xy, np.full(len(xy), self.radius[cls]), self.robot_radius, velocity, tracked,
                                  self.layout.count(cls))

    def _frame(self, cls: str, now_ns: int) -> tuple[int | None, np.ndarray]:
        """(stamp, (N, 2) float64 positions) of a class's latest detections; (None, none) if stale or none."""
        entry = self.detections.get(cls)
        if entry is None or now_ns - entry[0] > self.detection_timeout_ns:
            return None, np.zeros((0, 2))
        return entry[0], np.ascontiguousarray(entry[1], dtype=np.float64).reshape(-1, 2)

    def _track(self, cls: str, stamp: int | None, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(velocity, tracked) of the frame `stamp` of a class: `track_velocities` once per new frame."""
        last = self.tracks.get(cls)
        if stamp is not None and last is not None and last[0] == stamp:
            return last[2]
        if last is None or last[0] is None or stamp is None:
            previous, dt = (np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, dtype=bool)), 0.0
        else:
            previous, dt = last[1], (stamp - last[0]) / 1e9
        pose = np.array([self.odom.x, self.odom.y, self.odom.theta], dtype=np.float64)
        world, world_velocity, tracked, velocity = track_velocities(
            *previous, len(previous[0]), xy, pose, dt, self.velocity_gate_speed, self.velocity_smoothing)
        self.tracks[cls] = (stamp, (world, world_velocity, tracked), (velocity, tracked))
        return velocity, tracked

    def observation(self, now_ns: int) -> np.ndarray:
        """The observation in the model's layout; raises PackerError until scan, odom and goal exist."""
        if not self.ready:
            raise PackerError(f"not ready: no {', '.join(self.missing())} yet")
        distance, angle = self.goal_relative()
        human = robot = None
        if self.layout.semantic:
            human = self.detected("human", now_ns)
            robot = self.detected("robot", now_ns)
        return self.layout.pack(self.ranges, distance, angle, human=human, robot=robot, past_ranges=self.past_ranges)

    def pack(self, ranges: np.ndarray, goal_distance: float, goal_angle: float,
             human: tuple[float, float] | None = None, robot: tuple[float, float] | None = None) -> np.ndarray:
        """The observation from values sensed elsewhere: (B,) ranges (cleaned as a scan's), the goal's
        distance and angle, the nearest human's and robot's (clearance, angle) or None (nothing seen).
        The paper's layouts only: the motion inputs need detections and a history (`observation`)."""
        if self.layout != ObservationLayout(self.layout.num_beams, self.layout.semantic):
            raise PackerError(f"layout {self.layout.name} has motion inputs, which need the detections and the "
                              f"past scans: drive it through the bridge (observation()), not with sensed values")
        ranges = np.asarray(ranges)
        if ranges.shape != (self.layout.num_beams,):
            raise PackerError(f"ranges of shape {ranges.shape}, the model's layout needs ({self.layout.num_beams},)")
        if not (math.isfinite(goal_distance) and math.isfinite(goal_angle)):
            raise PackerError(f"goal distance {goal_distance} and angle {goal_angle} must be finite")
        return self.layout.pack(self._clean_ranges(ranges), goal_distance, goal_angle, human=human, robot=robot)
