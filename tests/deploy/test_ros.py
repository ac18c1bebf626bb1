"""ROS 2 CDR messages (rosbags) and key expressions: round trips, rejects, and an independent decoder."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from mcap_ros2._dynamic import generate_dynamic

from deploy.ros import messages as ros

# std_msgs/Header and builtin_interfaces/Time as ROS 2 ships them, the tail of every definition below
HEADER_MSG = """================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""

# The LaserScan definition as ROS 2 ships it (sensor_msgs/msg/LaserScan.msg, comments removed),
# written out here so the cross-check does not go through rosbags' own type store.
LASER_SCAN_MSG = """std_msgs/Header header
float32 angle_min
float32 angle_max
float32 angle_increment
float32 time_increment
float32 scan_time
float32 range_min
float32 range_max
float32[] ranges
float32[] intensities
""" + HEADER_MSG


TF_MESSAGE_MSG = """geometry_msgs/TransformStamped[] transforms
================================================================================
MSG: geometry_msgs/TransformStamped
std_msgs/Header header
string child_frame_id
geometry_msgs/Transform transform
================================================================================
MSG: geometry_msgs/Transform
geometry_msgs/Vector3 translation
geometry_msgs/Quaternion rotation
================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x
float64 y
float64 z
float64 w
""" + HEADER_MSG


def test_keys_follow_the_ros2dds_convention():
    assert ros.ros_key("scan") == "scan"
    assert ros.ros_key("cmd_vel", "tb3_0") == "tb3_0/cmd_vel"
    assert ros.ros_key("/clock", "tb3_0") == "clock"
    assert ros.ros_key("scan", "/tb3_0/") == "tb3_0/scan"
    t = ros.topics("tb3_0")
    assert (t.scan, t.odom, t.cmd_vel, t.clock) == ("tb3_0/scan", "tb3_0/odom", "tb3_0/cmd_vel", "clock")
    assert (t.tf, t.tf_static) == ("tf", "tf_static")
    assert t.goal_pose == "tb3_0/goal_pose"  # relative, as Nav2's bt_navigator subscribes it
    with pytest.raises(ValueError):
        ros.ros_key("sc*n")
    with pytest.raises(ValueError):
        ros.ros_key("/")


def test_the_ros2dds_namespace_prefixes_every_key_absolute_ones_included():
    # zenoh-bridge-ros2dds's `namespace: "/tb3_0"` (ros2_name_to_key_expr) on a robot started without one
    t = ros.topics("", "/tb3_0")
    assert (t.scan, t.cmd_vel, t.clock, t.tf, t.tf_static, t.goal_pose) == (
        "tb3_0/scan", "tb3_0/cmd_vel", "tb3_0/clock", "tb3_0/tf", "tb3_0/tf_static", "tb3_0/goal_pose")
    # both: the bridge's prefix comes first, then the ROS name resolved in the node namespace
    both = ros.topics("robot", "site")
    assert (both.scan, both.clock) == ("site/robot/scan", "site/clock")


def test_frames_match_bare_or_under_the_robot_prefix():
    assert ros.frame_matches("base_footprint", ros.BASE_FRAME, "tb3_0")
    assert ros.frame_matches("tb3_0/base_footprint", ros.BASE_FRAME, "tb3_0")
    assert ros.frame_matches("/tb3_0/base_footprint", ros.BASE_FRAME, "/tb3_0/")
    assert not ros.frame_matches("tb3_1/base_footprint", ros.BASE_FRAME, "tb3_0")
    assert not ros.frame_matches("tb3_0/base_footprint", ros.BASE_FRAME)
    assert not ros.frame_matches("odom", ros.BASE_FRAME, "tb3_0")


def test_tf_decodes_with_an_independent_decoder():
    data = ros.encode_tf([ros.planar_transform("odom", "base_footprint", 1.0, -2.0, 0.5, 3_000_000_007),
                          ros.planar_transform("base_link", "base_scan", -0.032, 0.0, 0.0, 0, z=0.172)])
    msg = generate_dynamic("tf2_msgs/msg/TFMessage", TF_MESSAGE_MSG)["tf2_msgs/msg/TFMessage"](data)
    frames = [(t.header.frame_id, t.child_frame_id) for t in msg.transforms]
    assert frames == [("odom", "base_footprint"), ("base_link", "base_scan")]
    first, second = msg.transforms
    assert (first.header.stamp.sec, first.header.stamp.nanosec) == (3, 7)
    assert (first.transform.translation.x, first.transform.translation.y) == (1.0, -2.0)
    assert math.isclose(first.transform.rotation.z, math.sin(0.25)) and math.isclose(first.transform.rotation.w,
                                                                                         math.cos(0.25))
    assert (second.transform.translation.x, second.transform.translation.z) == (-0.032, 0.172)
    back = ros.decode_tf(data)
    assert [(t.parent, t.child) for t in back] == frames and math.isclose(back[0].yaw, 0.5)


def test_either_cmd_vel_type_is_told_apart_by_its_payload():
    twist = ros.decode_any_cmd_vel(ros.encode_cmd_vel(0.2, 1.0, "Twist", 5))
    stamped = ros.decode_any_cmd_vel(ros.encode_cmd_vel(0.2, 1.0, "TwistStamped", 5))
    long_frame = ros.decode_any_cmd_vel(ros.encode_twist(0.1, -0.1, 9, "tb3_0/base_footprint"))
    assert (twist.v, twist.w, twist.stamp_ns) == (0.2, 1.0, None)
    assert (stamped.v, stamped.w, stamped.stamp_ns) == (0.2, 1.0, 5)
    assert (long_frame.v, long_frame.stamp_ns) == (0.1, 9)
    with pytest.raises(ros.RosDecodeError):
        ros.decode_any_cmd_vel(ros.encode_cmd_vel(0.2, 1.0, "Twist", 0)[:40])


def test_scan_decodes_with_an_independent_decoder():
    ranges = np.random.default_rng(0).uniform(0.12, 3.5, 360).astype(np.float32)
    data = ros.encode_scan(ranges, 2_250_000_000, 0.12, 3.5, 0.2)
    assert data[:4] == b"\x00\x01\x00\x00"
    msg = generate_dynamic("sensor_msgs/msg/LaserScan", LASER_SCAN_MSG)["sensor_msgs/msg/LaserScan"](data)
    np.testing.assert_array_equal(np.asarray(msg.ranges, dtype=np.float32), ranges)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (2, 250_000_000)
    assert msg.angle_min == 0.0
    assert math.isclose(msg.angle_increment, 2 * math.pi / 360, rel_tol=1e-6)
    assert math.isclose(msg.range_min, 0.12, rel_tol=1e-6) and math.isclose(msg.range_max, 3.5, rel_tol=1e-6)


def test_twist_bytes_are_plain_cdr():
    assert ros.encode_cmd_vel(0.1, -0.5, "Twist", 0) == b"\x00\x01\x00\x00" + struct.pack("<6d", 0.1, 0, 0, 0, 0, -0.5)


def test_round_trips():
    o = ros.decode_odometry(ros.encode_odometry((1.0, -2.0, 3.0), (0.1, -0.2), 17))
    assert (o.stamp_ns, o.x, o.y, o.v, o.w) == (17, 1.0, -2.0, 0.1, -0.2)
    assert math.isclose(o.theta, 3.0, abs_tol=1e-9)
    for yaw in (-math.pi + 1e-9, -1.0, 0.0, 0.5, math.pi):
        assert math.isclose(ros.yaw_of_quaternion(*ros.quaternion_of_yaw(yaw)), yaw, abs_tol=1e-12)
    for kind in ("Twist", "TwistStamped"):
        c = ros.decode_cmd_vel(ros.encode_cmd_vel(0.2, 1.0, kind, 5), kind)
        assert (c.v, c.w) == (0.2, 1.0)
    assert ros.decode_clock(ros.encode_clock(123_456_789_012)) == 123_456_789_012
    p = ros.decode_point(ros.encode_point(1.5, -0.5, 9))
    assert (p.x, p.y, p.frame_id) == (1.5, -0.5, ros.BASE_FRAME)
    pa = ros.decode_pose_array(ros.encode_pose_array(np.array([[1.0, 2.0], [3.0, -4.0]]), 9))
    np.testing.assert_array_equal(pa.xy, [[1.0, 2.0], [3.0, -4.0]])
    assert ros.decode_pose_array(ros.encode_pose_array(np.zeros((0, 2)), 9)).xy.shape == (0, 2)
    g = ros.decode_pose_stamped(ros.encode_pose_stamped(2.0, -1.0, 1.25, 11, "map"))
    assert (g.stamp_ns, g.frame_id, g.x, g.y) == (11, "map", 2.0, -1.0) and math.isclose(g.yaw, 1.25)


@pytest.mark.parametrize("payload", [
    b"", b"\x00", b"garbage!", b"\x00\x01\x00\x00", b"\x00\x01\x00\x00" + bytes(20),
    b"\x00\x01\x00\x00" + b"\xff" * 60, b"\x00\x01\x00\x00" + bytes(100_000),
])
def test_garbage_is_rejected_with_a_reason(payload):
    for decode in (ros.decode_scan, ros.decode_odometry, ros.decode_clock, ros.decode_point, ros.decode_pose_array,
                   ros.decode_tf, ros.decode_pose_stamped, ros.decode_any_cmd_vel,
                   lambda d: ros.decode_cmd_vel(d, "Twist"), lambda d: ros.decode_cmd_vel(d, "TwistStamped")):
        try:
            decode(payload)
        except ros.RosDecodeError as e:
            assert str(e)


def test_non_finite_values_are_rejected():
    with pytest.raises(ros.RosDecodeError, match="not finite"):
        ros.decode_cmd_vel(ros.encode_cmd_vel(float("nan"), 0.0, "Twist", 0), "Twist")
    with pytest.raises(ros.RosDecodeError, match="not finite"):
        ros.decode_odometry(ros.encode_odometry((float("inf"), 0.0, 0.0), (0.0, 0.0), 0))
    with pytest.raises(ros.RosDecodeError, match="not finite"):
        ros.decode_point(ros.encode_point(float("nan"), 0.0, 0))
    with pytest.raises(ros.RosDecodeError):
        ros.decode_scan(ros.encode_scan(np.ones(360), 0, 3.5, 0.12, 0.2))  # range_min > range_max
    with pytest.raises(ros.RosDecodeError, match="exceeds"):
        ros.decode_scan(ros.encode_scan(np.ones(20_000), 0, 0.12, 3.5, 0.2))
    with pytest.raises(ros.RosDecodeError, match="not finite"):
        ros.decode_tf(ros.encode_tf([ros.planar_transform("odom", "base_footprint", float("nan"), 0.0, 0.0, 0)]))
    with pytest.raises(ros.RosDecodeError, match="unit quaternion"):
        ros.decode_pose_stamped(bytes(ros.encode_pose_stamped(0.0, 0.0, 0.0, 0)[:-8]) + bytes(8))  # w = 0: all zero
    with pytest.raises(ros.RosDecodeError, match="distinct frame names"):
        ros.decode_tf(ros.encode_tf([ros.planar_transform("odom", "", 0.0, 0.0, 0.0, 0)]))
    with pytest.raises(ros.RosDecodeError, match="distinct frame names"):
        ros.decode_tf(ros.encode_tf([ros.planar_transform("odom", "/odom", 0.0, 0.0, 0.0, 0)]))


# ---- the hand-written CDR (deploy.ros.cdr) against rosbags' serializer --------------------------
def _rosbags(msg, msgtype: str) -> bytes:
    return bytes(ros.typestore().serialize_cdr(msg, msgtype))


def _rosbags_pose(x: float, y: float, yaw: float):
    ts = ros.typestore().types
    qx, qy, qz, qw = ros.quaternion_of_yaw(yaw)
    return ts["geometry_msgs/msg/Pose"](position=ts["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                        orientation=ts["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))


def _rosbags_header(stamp: int, frame_id: str):
    ts = ros.typestore().types
    return ts["std_msgs/msg/Header"](stamp=ros.time_msg(stamp), frame_id=frame_id)


# frame names of every length modulo 8 (each pads the doubles after it differently), and non-ASCII
FRAMES = ["", "o", "ab", "odo", "odom", "tb3_0", "base_f", "base_sc", "base_footprint", "räder"]


@pytest.mark.parametrize("frame_id", FRAMES)
def test_odometry_bytes_are_rosbags_bytes(frame_id):
    ts = ros.typestore().types
    rng = np.random.default_rng(len(frame_id))
    for child in FRAMES:
        x, y, yaw, v, w = rng.normal(size=5) * 10
        stamp = int(rng.integers(0, 2**31 * 10**9))
        twist = ts[ros.TWIST](linear=ts["geometry_msgs/msg/Vector3"](x=v, y=0.0, z=0.0),
                              angular=ts["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=w))
        expected = _rosbags(ts[ros.ODOMETRY](
            header=_rosbags_header(stamp, frame_id), child_frame_id=child,
            pose=ts["geometry_msgs/msg/PoseWithCovariance"](pose=_rosbags_pose(x, y, yaw), covariance=np.zeros(36)),
            twist=ts["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36))), ros.ODOMETRY)
        assert ros.encode_odometry((x, y, yaw), (v, w), stamp, frame_id, child) == expected


@pytest.mark.parametrize("frame_id", FRAMES)
def test_pose_array_bytes_are_rosbags_bytes(frame_id):
    ts = ros.typestore().types
    rng = np.random.default_rng(len(frame_id))
    for n in (0, 1, 2, 7):
        xy = rng.normal(size=(n, 2)) * 5
        stamp = int(rng.integers(0, 2**31 * 10**9))
        expected = _rosbags(ts[ros.POSE_ARRAY](header=_rosbags_header(stamp, frame_id),
                                               poses=[_rosbags_pose(x, y, 0.0) for x, y in xy]), ros.POSE_ARRAY)
        assert ros.encode_pose_array(xy, stamp, frame_id) == expected


def test_tf_and_clock_bytes_are_rosbags_bytes():
    ts = ros.typestore().types
    rng = np.random.default_rng(3)
    for n in (0, 1, 3):
        transforms = [ros.planar_transform(*rng.choice(FRAMES, 2), *rng.normal(size=3),
                                           int(rng.integers(0, 2**31 * 10**9)), z=float(rng.normal()))
                      for _ in range(n)]
        V, Q = ts["geometry_msgs/msg/Vector3"], ts["geometry_msgs/msg/Quaternion"]
        expected = _rosbags(ts[ros.TF_MESSAGE](transforms=[ts["geometry_msgs/msg/TransformStamped"](
            header=_rosbags_header(t.stamp_ns, t.parent), child_frame_id=t.child,
            transform=ts["geometry_msgs/msg/Transform"](translation=V(*t.translation), rotation=Q(*t.rotation)))
            for t in transforms]), ros.TF_MESSAGE)
        assert ros.encode_tf(transforms) == expected
    for stamp in (0, 1, 999_999_999, 1_000_000_000, 1_765_000_000_123_456_789):
        assert ros.encode_clock(stamp) == _rosbags(ts[ros.CLOCK](clock=ros.time_msg(stamp)), ros.CLOCK)


@pytest.mark.parametrize("frame_id", FRAMES)
def test_command_bytes_are_rosbags_bytes(frame_id):
    ts = ros.typestore().types
    V = ts["geometry_msgs/msg/Vector3"]
    rng = np.random.default_rng(len(frame_id) + 100)
    v, w = rng.normal(size=2)
    stamp = int(rng.integers(0, 2**31 * 10**9))
    twist = ts[ros.TWIST](linear=V(x=v, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=w))
    assert ros.encode_twist(v, w) == _rosbags(twist, ros.TWIST)
    assert ros.encode_twist(v, w, stamp, frame_id) == _rosbags(
        ts[ros.TWIST_STAMPED](header=_rosbags_header(stamp, frame_id), twist=twist), ros.TWIST_STAMPED)
