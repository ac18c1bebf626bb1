"""ROS 2 CDR messages (rosbags) and key expressions: round trips, rejects, and an independent decoder."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from mcap_ros2._dynamic import generate_dynamic

from deploy.ros import messages as ros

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
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""


def test_keys_follow_the_ros2dds_convention():
    assert ros.ros_key("scan") == "scan"
    assert ros.ros_key("cmd_vel", "tb3_0") == "tb3_0/cmd_vel"
    assert ros.ros_key("/clock", "tb3_0") == "clock"
    assert ros.ros_key("scan", "/tb3_0/") == "tb3_0/scan"
    t = ros.topics("tb3_0")
    assert (t.scan, t.odom, t.cmd_vel, t.clock) == ("tb3_0/scan", "tb3_0/odom", "tb3_0/cmd_vel", "clock")
    with pytest.raises(ValueError):
        ros.ros_key("sc*n")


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


@pytest.mark.parametrize("payload", [
    b"", b"\x00", b"garbage!", b"\x00\x01\x00\x00", b"\x00\x01\x00\x00" + bytes(20),
    b"\x00\x01\x00\x00" + b"\xff" * 60, b"\x00\x01\x00\x00" + bytes(100_000),
])
def test_garbage_is_rejected_with_a_reason(payload):
    for decode in (ros.decode_scan, ros.decode_odometry, ros.decode_clock, ros.decode_point, ros.decode_pose_array,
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
