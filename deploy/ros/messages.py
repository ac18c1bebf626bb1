"""ROS 2 messages over zenoh: CDR encoding with rosbags, and the key expressions of the topics.

Odometry, TFMessage, PoseArray, Clock and the commands, published at 10-20 Hz, are written by hand
(`deploy.ros.cdr`, the same bytes as rosbags'); everything else and every decoder is rosbags'.

The bridge and the agent speak the ROS 2 message types a Turtlebot3 speaks, with the raw CDR
payloads (4-byte encapsulation header `00 01 00 00`, little endian) that zenoh-bridge-ros2dds
forwards, so a real robot behind that bridge could stand in for the simulated one.

Key convention (zenoh-bridge-ros2dds, `ros2_name_to_key_expr`): a ROS topic name without its
leading slash. A relative topic (`scan`) resolves under the robot's node namespace (`tb3_0/scan`);
an absolute one (`/clock`) does not (`clock`), as in ROS name resolution; zenoh-bridge-ros2dds's
own `namespace` option then prefixes every key, absolute ones included (`ros_key`).
Frames are the Burger's (REP 105, its URDF), bare or under a namespaced robot's prefix (`frame_matches`).

Every decoder validates what it returns (finite numbers, sane sizes) and raises `RosDecodeError`
with a reason; callers drop the sample, count it and log it. Nothing here talks to zenoh.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import msgspec
import numpy as np
from rosbags.typesys import Stores, get_typestore

from deploy.ros import cdr

LASER_SCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
CLOCK = "rosgraph_msgs/msg/Clock"
POINT_STAMPED = "geometry_msgs/msg/PointStamped"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
CMD_VEL_TYPES = {"Twist": TWIST, "TwistStamped": TWIST_STAMPED}
JAZZY_CMD_VEL = TWIST_STAMPED  # what a Jazzy Turtlebot3 bring-up subscribes (enable_stamped_cmd_vel: true)

# Frames (REP 105 and the Turtlebot3 URDF)
ODOM_FRAME = "odom"
BASE_FRAME = "base_footprint"
BASE_LINK_FRAME = "base_link"
SCAN_FRAME = "base_scan"
# The Burger's fixed frames, turtlebot3_description urdf/turtlebot3_burger.urdf (what its
# robot_state_publisher puts on /tf_static): base_joint and scan_joint, no rotation
BASE_LINK_IN_FOOTPRINT = (0.0, 0.0, 0.010)  # [m] base_link in base_footprint
SCAN_HEIGHT = 0.172  # [m] base_scan above base_link; its x (-0.032 m, behind the centre) is arena.laser_offset_x

# Payload limits: anything larger is rejected before decoding (a 360-beam scan is ~1.5-3 KB).
MAX_PAYLOAD_BYTES = {
    LASER_SCAN: 64 * 1024,
    ODOMETRY: 4 * 1024,
    TWIST: 256,
    TWIST_STAMPED: 1024,
    CLOCK: 64,
    POINT_STAMPED: 1024,
    POSE_ARRAY: 64 * 1024,
    POSE_STAMPED: 1024,
    TF_MESSAGE: 64 * 1024,
}
MAX_BEAMS = 4096
MAX_TRANSFORMS = 256  # transforms in one TFMessage (a robot's tree has a handful)


class RosDecodeError(ValueError):
    """A payload that is not a valid message of the expected type; the message says why."""


@lru_cache(maxsize=1)
def typestore():
    """The rosbags type store (ROS 2 Jazzy; Humble encodes these types to the same bytes)."""
    return get_typestore(Stores.ROS2_JAZZY)


# ---- keys -------------------------------------------------------------------------------------
def ros_key(topic: str, namespace: str = "", ros2dds_namespace: str = "") -> str:
    """The zenoh key of a ROS 2 topic, as zenoh-bridge-ros2dds maps it.

    Two namespaces, applied in this order (docs/deploy.md, "Namespaces"):
    - `namespace`, the ROS node namespace (`ros2 launch ... namespace:=tb3_0`): ROS name resolution
      puts a relative name under it (`scan` -> `/tb3_0/scan`) and leaves an absolute one (`/clock`);
    - `ros2dds_namespace`, zenoh-bridge-ros2dds's own `namespace` option: prefixed to every name,
      absolute ones included (`ros2_name_to_key_expr`), so `/clock` -> `tb3_0/clock`.
    The key is the resulting name without its leading `/`.

    >>> ros_key("scan"), ros_key("scan", "tb3_0"), ros_key("/clock", "tb3_0"), ros_key("cmd_vel", "/tb3_0/")
    ('scan', 'tb3_0/scan', 'clock', 'tb3_0/cmd_vel')
    >>> ros_key("/clock", ros2dds_namespace="/tb3_0"), ros_key("scan", "a", "b")
    ('tb3_0/clock', 'b/a/scan')
    """
    name = _clean(topic)
    if not name:
        raise ValueError(f"empty topic name {topic!r}")
    ns = "" if topic.strip().startswith("/") else _clean(namespace)
    return "/".join(p for p in (_clean(ros2dds_namespace), ns, name) if p)


@dataclass(frozen=True)
class Topics:
    """Every key the bridge and the agent use, for one robot (see docs/deploy.md)."""

    scan: str
    odom: str
    cmd_vel: str
    clock: str  # absolute: /clock
    tf: str  # absolute: /tf
    tf_static: str  # absolute: /tf_static
    goal_pose: str  # relative, as Nav2's bt_navigator subscribes it: /goal_pose (RViz2's "2D Goal Pose"), /ns/goal_pose
    goal: str
    humans: str
    robots: str
    sim_reset: str
    sim_state: str
    sim_snapshot: str


def _plain(value):
    """msgspec's hook for what it does not encode itself: numpy scalars as Python numbers."""
    if isinstance(value, np.generic):
        return value.item()
    raise NotImplementedError(f"{type(value).__name__} is not JSON")


_JSON_ENCODER = msgspec.json.Encoder(enc_hook=_plain)
_JSON_DECODER = msgspec.json.Decoder()


def encode_json(body: dict) -> bytes:
    """A sim/* JSON payload (sim/state at 10 Hz: msgspec's encoder, several times json's)."""
    return _JSON_ENCODER.encode(body)


def decode_json(payload: bytes) -> dict:
    """A sim/* JSON payload as a dict; `RosDecodeError` for anything else (not JSON, not an object)."""
    try:
        body = _JSON_DECODER.decode(payload)
    except msgspec.DecodeError as e:
        raise RosDecodeError(f"not JSON: {e}") from None
    if not isinstance(body, dict):
        raise RosDecodeError(f"a JSON object expected, not {type(body).__name__}")
    return body


def topics(namespace: str = "", ros2dds_namespace: str = "") -> Topics:
    """The keys of one robot: `[ns/]scan`, `[ns/]odom`, `[ns/]cmd_vel`, `clock`, `tf` (absolute), ...

    `namespace` is the ROS node namespace, `ros2dds_namespace` zenoh-bridge-ros2dds's (`ros_key`)."""
    def key(topic: str) -> str:
        return ros_key(topic, namespace, ros2dds_namespace)

    return Topics(
        scan=key("scan"), odom=key("odom"), cmd_vel=key("cmd_vel"),
        clock=key("/clock"), tf=key("/tf"), tf_static=key("/tf_static"), goal_pose=key("goal_pose"),
        goal=key("marker/goal"), humans=key("detections/humans"), robots=key("detections/robots"),
        sim_reset=key("sim/reset"), sim_state=key("sim/state"), sim_snapshot=key("sim/snapshot"),
    )


def _clean(name: str) -> str:
    parts = [p for p in name.strip().split("/") if p]
    for p in parts:
        if any(c in p for c in "*$?#§"):
            raise ValueError(f"invalid ROS name {name!r}")
    return "/".join(parts)


def is_robot_frame(frame: str, prefix: str = "") -> bool:
    """Whether `frame` is the robot's own planar frame: base_footprint, or base_link (the same pose
    1 cm higher), bare or under the frame prefix (`frame_matches`)."""
    return frame_matches(frame, BASE_FRAME, prefix) or frame_matches(frame, BASE_LINK_FRAME, prefix)


def frame_matches(frame: str, expected: str, prefix: str = "") -> bool:
    """Whether `frame` names the frame `expected`, bare or under a frame prefix.

    A namespaced Turtlebot3 (the multi-robot launch files, robot_state_publisher's `frame_prefix`)
    names its frames `tb3_0/base_footprint`; a single robot `base_footprint`. Both are accepted,
    with or without a leading `/` (tf2 itself strips it).

    >>> frame_matches("tb3_0/base_footprint", "base_footprint", "tb3_0"), frame_matches("odom", "base_footprint")
    (True, False)
    """
    frame = frame.strip().lstrip("/")
    prefix = prefix.strip().strip("/")
    return frame == expected or (bool(prefix) and frame == f"{prefix}/{expected}")


# ---- time -------------------------------------------------------------------------------------
def time_msg(stamp_ns: int):
    """builtin_interfaces/Time from integer nanoseconds."""
    T = typestore().types["builtin_interfaces/msg/Time"]
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return T(sec=sec, nanosec=nanosec)


def stamp_ns(time) -> int:
    """Integer nanoseconds of a builtin_interfaces/Time."""
    return int(time.sec) * 1_000_000_000 + int(time.nanosec)


def _header(stamp: int, frame_id: str):
    return typestore().types["std_msgs/msg/Header"](stamp=time_msg(stamp), frame_id=frame_id)


# ---- encoding ---------------------------------------------------------------------------------
def encode_scan(ranges: np.ndarray, stamp: int, range_min: float, range_max: float, scan_time: float,
                frame_id: str = SCAN_FRAME) -> bytes:
    """sensor_msgs/LaserScan: beam i at angle i * 2pi/B from the heading, CCW (the LDS-01 layout)."""
    ranges = np.ascontiguousarray(ranges, dtype=np.float32)
    n = ranges.shape[0]
    increment = 2.0 * math.pi / n
    msg = typestore().types[LASER_SCAN](
        header=_header(stamp, frame_id),
        angle_min=0.0,
        angle_max=increment * (n - 1),
        angle_increment=increment,
        time_increment=scan_time / n,
        scan_time=scan_time,
        range_min=range_min,
        range_max=range_max,
        ranges=ranges,
        intensities=np.zeros(0, dtype=np.float32),
    )
    return bytes(typestore().serialize_cdr(msg, LASER_SCAN))


def encode_odometry(pose: tuple[float, float, float], velocity: tuple[float, float], stamp: int,
                    frame_id: str = ODOM_FRAME, child_frame_id: str = BASE_FRAME) -> bytes:
    """nav_msgs/Odometry: planar pose (x, y, yaw) in the odom frame, body-frame twist (v, w)."""
    x, y, theta = pose
    v, w = velocity
    return cdr.odometry(stamp, frame_id, child_frame_id, (float(x), float(y), 0.0, *quaternion_of_yaw(theta)),
                        (float(v), 0.0, 0.0, 0.0, 0.0, float(w)))


def encode_twist(v: float, w: float, stamp: int | None = None, frame_id: str = BASE_FRAME) -> bytes:
    """geometry_msgs/Twist, or TwistStamped when a stamp is given."""
    if stamp is None:
        return cdr.twist(float(v), float(w))
    return cdr.twist_stamped(stamp, frame_id, float(v), float(w))


def encode_cmd_vel(v: float, w: float, cmd_vel_type: str, stamp: int) -> bytes:
    """A velocity command of the configured type (`Twist` or `TwistStamped`)."""
    return encode_twist(v, w, stamp if _cmd_vel_msgtype(cmd_vel_type) == TWIST_STAMPED else None)


def announced_cmd_vel_type(cmd_vel_type: str) -> str:
    """The ROS type a cmd_vel subscriber announces for a cmd_vel type setting: the one named, or
    for `auto` the Jazzy bring-up's (TwistStamped)."""
    return JAZZY_CMD_VEL if cmd_vel_type == "auto" else _cmd_vel_msgtype(cmd_vel_type)


def encode_clock(stamp: int) -> bytes:
    """rosgraph_msgs/Clock."""
    return cdr.clock(stamp)


def encode_point(x: float, y: float, stamp: int, frame_id: str = BASE_FRAME) -> bytes:
    """geometry_msgs/PointStamped (z = 0)."""
    ts = typestore().types
    msg = ts[POINT_STAMPED](header=_header(stamp, frame_id), point=ts["geometry_msgs/msg/Point"](x=x, y=y, z=0.0))
    return bytes(typestore().serialize_cdr(msg, POINT_STAMPED))


def encode_pose_array(points: np.ndarray, stamp: int, frame_id: str = BASE_FRAME) -> bytes:
    """geometry_msgs/PoseArray of planar positions (N, 2) with identity orientation."""
    xy = np.asarray(points, dtype=np.float64).reshape(-1, 2).tolist()
    return cdr.pose_array(stamp, frame_id, [(x, y, 0.0, 0.0, 0.0, 0.0, 1.0) for x, y in xy])


@dataclass(frozen=True)
class Transform:
    """One geometry_msgs/TransformStamped: the pose of `child` in `parent` at `stamp_ns`."""

    stamp_ns: int
    parent: str
    child: str
    translation: tuple[float, float, float]  # [m]
    rotation: tuple[float, float, float, float]  # unit quaternion (x, y, z, w)

    @property
    def yaw(self) -> float:
        return yaw_of_quaternion(*self.rotation)


def planar_transform(parent: str, child: str, x: float, y: float, yaw: float, stamp: int, z: float = 0.0) -> Transform:
    """A Transform turning by `yaw` about z only, as every frame of a planar robot does."""
    return Transform(int(stamp), parent, child, (float(x), float(y), float(z)), quaternion_of_yaw(yaw))


def burger_static_transforms(stamp: int, laser_x: float) -> list[Transform]:
    """base_footprint -> base_link -> base_scan, the Burger's /tf_static; `laser_x` is the laser's x in
    base_link, where the simulator casts from (`arena.laser_offset_x`, the URDF's -0.032 m)."""
    return [planar_transform(BASE_FRAME, BASE_LINK_FRAME, *BASE_LINK_IN_FOOTPRINT[:2], 0.0, stamp,
                             z=BASE_LINK_IN_FOOTPRINT[2]),
            planar_transform(BASE_LINK_FRAME, SCAN_FRAME, laser_x, 0.0, 0.0, stamp, z=SCAN_HEIGHT)]


def encode_tf(transforms: list[Transform]) -> bytes:
    """tf2_msgs/TFMessage, what /tf and /tf_static carry."""
    return cdr.tf_message([(t.stamp_ns, t.parent, t.child, (*map(float, t.translation), *map(float, t.rotation)))
                           for t in transforms])


def encode_pose_stamped(x: float, y: float, yaw: float, stamp: int, frame_id: str = ODOM_FRAME) -> bytes:
    """geometry_msgs/PoseStamped of a planar pose, what RViz2's "2D Goal Pose" publishes."""
    msg = typestore().types[POSE_STAMPED](header=_header(stamp, frame_id), pose=_pose(x, y, yaw))
    return bytes(typestore().serialize_cdr(msg, POSE_STAMPED))


def quaternion_of_yaw(theta: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the rotation by `theta` [rad] about z: a planar heading as ROS orientations carry it."""
    return 0.0, 0.0, math.sin(theta / 2.0), math.cos(theta / 2.0)


def yaw_of_quaternion(x: float, y: float, z: float, w: float) -> float:
    """The heading [rad] (rotation about z) of a unit quaternion (x, y, z, w), in [-pi, pi]."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _pose(x: float, y: float, theta: float):
    ts = typestore().types
    qx, qy, qz, qw = quaternion_of_yaw(theta)
    return ts["geometry_msgs/msg/Pose"](
        position=ts["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
        orientation=ts["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
    )


# ---- decoding ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Scan:
    """A LaserScan as the packer needs it: beam j at angle_min + j * angle_increment [rad] in `frame_id`."""

    stamp_ns: int
    ranges: np.ndarray  # (B,) float32 as sent: 0.0, inf, NaN are a driver's "no return" (common/arena/readings.py)
    angle_min: float
    angle_increment: float  # either sign; nonzero unless the scan has one beam
    range_min: float
    range_max: float
    frame_id: str = SCAN_FRAME


@dataclass(frozen=True)
class Odom:
    stamp_ns: int
    x: float
    y: float
    theta: float
    v: float
    w: float
    frame_id: str = ODOM_FRAME  # the odometry's frame as the robot names it (`tb3_0/odom` with a frame prefix)


@dataclass(frozen=True)
class Command:
    v: float
    w: float
    stamp_ns: int | None  # TwistStamped only


@dataclass(frozen=True)
class Point:
    stamp_ns: int
    frame_id: str
    x: float
    y: float


@dataclass(frozen=True)
class Points:
    stamp_ns: int
    frame_id: str
    xy: np.ndarray  # (N, 2) float64


@dataclass(frozen=True)
class Pose:
    """A PoseStamped reduced to the plane."""

    stamp_ns: int
    frame_id: str
    x: float
    y: float
    yaw: float


def _deserialize(data: bytes, msgtype: str):
    limit = MAX_PAYLOAD_BYTES.get(msgtype, 64 * 1024)
    if len(data) > limit:
        raise RosDecodeError(f"{msgtype}: payload of {len(data)} bytes exceeds the limit of {limit}")
    if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
        raise RosDecodeError(f"{msgtype}: not a CDR payload (encapsulation header {bytes(data[:4]).hex()})")
    try:
        return typestore().deserialize_cdr(data, msgtype)
    except Exception as e:  # rosbags raises SerdeError, struct.error, IndexError, UnicodeDecodeError...
        raise RosDecodeError(f"{msgtype}: {type(e).__name__}: {e}") from None


def _finite(msgtype: str, **values: float) -> None:
    for name, value in values.items():
        if not math.isfinite(value):
            raise RosDecodeError(f"{msgtype}: {name} is not finite ({value})")


def decode_scan(data: bytes) -> Scan:
    """A LaserScan of any beam count and angle range; its ranges may hold anything (the packer reads
    them, `common/arena/readings.py`), its geometry must be sane: finite angles, a nonzero increment of
    at most a turn (any, for a single beam), 0 <= range_min < range_max, both finite."""
    m = _deserialize(data, LASER_SCAN)
    n = len(m.ranges)
    if not 0 < n <= MAX_BEAMS:
        raise RosDecodeError(f"{LASER_SCAN}: {n} ranges (allowed 1..{MAX_BEAMS})")
    _finite(LASER_SCAN, angle_min=m.angle_min, angle_increment=m.angle_increment,
            range_min=m.range_min, range_max=m.range_max)
    if not abs(m.angle_increment) <= 2 * math.pi or (n > 1 and m.angle_increment == 0):
        raise RosDecodeError(f"{LASER_SCAN}: angle_increment {m.angle_increment} for {n} beams "
                             f"(allowed: nonzero, at most 2pi either way)")
    if not 0 <= m.range_min < m.range_max:
        raise RosDecodeError(f"{LASER_SCAN}: range_min {m.range_min} / range_max {m.range_max} inconsistent")
    return Scan(stamp_ns(m.header.stamp), np.asarray(m.ranges, dtype=np.float32), float(m.angle_min),
                float(m.angle_increment), float(m.range_min), float(m.range_max), m.header.frame_id)


def decode_odometry(data: bytes) -> Odom:
    """An Odometry reduced to the plane: x, y, yaw, forward and angular velocity, and its frame."""
    m = _deserialize(data, ODOMETRY)
    p, t = m.pose.pose.position, m.twist.twist
    _finite(ODOMETRY, x=p.x, y=p.y, v=t.linear.x, w=t.angular.z)
    yaw = yaw_of_quaternion(*_unit_quaternion(ODOMETRY, m.pose.pose.orientation))
    return Odom(stamp_ns(m.header.stamp), float(p.x), float(p.y), yaw, float(t.linear.x), float(t.angular.z),
                m.header.frame_id.strip().lstrip("/") or ODOM_FRAME)


def decode_cmd_vel(data: bytes, cmd_vel_type: str) -> Command:
    """A Twist or TwistStamped velocity command; non-finite velocities are rejected."""
    msgtype = _cmd_vel_msgtype(cmd_vel_type)
    m = _deserialize(data, msgtype)
    if msgtype == TWIST_STAMPED:
        twist, stamp = m.twist, stamp_ns(m.header.stamp)
    else:
        twist, stamp = m, None
    _finite(msgtype, **{"linear.x": twist.linear.x, "angular.z": twist.angular.z})
    return Command(float(twist.linear.x), float(twist.angular.z), stamp)


TWIST_CDR_BYTES = 4 + 6 * 8  # a Twist is exactly its header and six doubles; a TwistStamped is longer


def decode_any_cmd_vel(data: bytes) -> Command:
    """A velocity command of either type, told apart by the payload: a Twist is exactly 52 bytes
    of CDR, a TwistStamped (header first) at least 68. `Command.stamp_ns` is None for a Twist."""
    return decode_cmd_vel(data, "Twist" if len(data) == TWIST_CDR_BYTES else "TwistStamped")


def decode_clock(data: bytes) -> int:
    """Simulated time in nanoseconds from a rosgraph_msgs/Clock."""
    t = stamp_ns(_deserialize(data, CLOCK).clock)
    if t < 0:
        raise RosDecodeError(f"{CLOCK}: negative time {t}")
    return t


def decode_point(data: bytes) -> Point:
    """A PointStamped, planar."""
    m = _deserialize(data, POINT_STAMPED)
    _finite(POINT_STAMPED, x=m.point.x, y=m.point.y)
    return Point(stamp_ns(m.header.stamp), m.header.frame_id, float(m.point.x), float(m.point.y))


def decode_pose_array(data: bytes) -> Points:
    """A PoseArray reduced to the planar positions (N, 2)."""
    m = _deserialize(data, POSE_ARRAY)
    xy = np.array([[p.position.x, p.position.y] for p in m.poses], dtype=np.float64).reshape(-1, 2)
    if not np.all(np.isfinite(xy)):
        raise RosDecodeError(f"{POSE_ARRAY}: a position is not finite")
    return Points(stamp_ns(m.header.stamp), m.header.frame_id, xy)


def _cmd_vel_msgtype(cmd_vel_type: str) -> str:
    try:
        return CMD_VEL_TYPES[cmd_vel_type]
    except KeyError:
        raise ValueError(f"cmd_vel type must be one of {', '.join(CMD_VEL_TYPES)}, got {cmd_vel_type!r}") from None


def _unit_quaternion(msgtype: str, q) -> tuple[float, float, float, float]:
    _finite(msgtype, qx=q.x, qy=q.y, qz=q.z, qw=q.w)
    norm = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)
    if not 0.5 < norm < 1.5:
        raise RosDecodeError(f"{msgtype}: orientation is not a unit quaternion (norm {norm:.3g})")
    return float(q.x) / norm, float(q.y) / norm, float(q.z) / norm, float(q.w) / norm


def decode_tf(data: bytes) -> list[Transform]:
    """A TFMessage: every transform checked (frames named and distinct, finite, unit rotation)."""
    m = _deserialize(data, TF_MESSAGE)
    if len(m.transforms) > MAX_TRANSFORMS:
        raise RosDecodeError(f"{TF_MESSAGE}: {len(m.transforms)} transforms (allowed up to {MAX_TRANSFORMS})")
    out = []
    for t in m.transforms:
        parent, child = t.header.frame_id.strip().lstrip("/"), t.child_frame_id.strip().lstrip("/")
        if not parent or not child or parent == child:
            raise RosDecodeError(f"{TF_MESSAGE}: transform {parent!r} -> {child!r} needs two distinct frame names")
        p = t.transform.translation
        _finite(TF_MESSAGE, x=p.x, y=p.y, z=p.z)
        out.append(Transform(stamp_ns(t.header.stamp), parent, child, (float(p.x), float(p.y), float(p.z)),
                             _unit_quaternion(TF_MESSAGE, t.transform.rotation)))
    return out


def decode_pose_stamped(data: bytes) -> Pose:
    """A PoseStamped reduced to the plane (x, y, heading about z)."""
    m = _deserialize(data, POSE_STAMPED)
    p = m.pose.position
    _finite(POSE_STAMPED, x=p.x, y=p.y)
    yaw = yaw_of_quaternion(*_unit_quaternion(POSE_STAMPED, m.pose.orientation))
    return Pose(stamp_ns(m.header.stamp), m.header.frame_id, float(p.x), float(p.y), yaw)
