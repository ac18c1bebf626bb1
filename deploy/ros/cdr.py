"""CDR by hand for the fixed-layout messages the bridge and the planners publish at 10-20 Hz.

rosbags builds a message object tree and walks it per sample (Odometry: about 70 us, a PoseArray
of 6 people about 60 us); these functions write the same bytes with `struct` (a few us), which
matters where the lock-stepped evaluation is CPU-bound. They cover exactly what `deploy.ros.messages`
encodes this way: Odometry (planar pose, body twist, zero covariances), TFMessage, PoseArray
(planar positions, identity orientations), Twist and TwistStamped (planar commands) and Clock.
`tests/deploy/test_ros.py` pins every one to rosbags' serialization byte for byte; every other
message, and every decoder, is rosbags'.

XCDR1, little endian (encapsulation `00 01 00 00`): each primitive is aligned to its own size
counted from the end of the 4-byte encapsulation header, padded with zeros; a string is a uint32
length (with its terminating NUL), the UTF-8 bytes and the NUL; a sequence a uint32 count, then its
elements.
"""

from __future__ import annotations

import struct

ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR_LE
_TIME = struct.Struct("<iI")  # builtin_interfaces/Time: int32 sec, uint32 nanosec
_UINT32 = struct.Struct("<I")
_POSE = struct.Struct("<7d")  # geometry_msgs/Pose (and Transform): x y z, qx qy qz qw
_TWIST = struct.Struct("<6d")  # geometry_msgs/Twist: linear xyz, angular xyz
_ZERO_COVARIANCE = bytes(36 * 8)  # float64[36] of zeros
_NS_PER_S = 1_000_000_000


def _align(buf: bytearray, size: int) -> None:
    buf.extend(b"\x00" * (-(len(buf) - len(ENCAPSULATION)) % size))


def _string(buf: bytearray, text: str) -> None:
    data = text.encode("utf-8")
    _align(buf, 4)
    buf += _UINT32.pack(len(data) + 1)
    buf += data
    buf += b"\x00"


def _header(buf: bytearray, stamp_ns: int, frame_id: str) -> None:
    """std_msgs/Header: the stamp, then frame_id."""
    _align(buf, 4)
    buf += _TIME.pack(*divmod(int(stamp_ns), _NS_PER_S))
    _string(buf, frame_id)


def odometry(stamp_ns: int, frame_id: str, child_frame_id: str, pose: tuple, twist: tuple) -> bytes:
    """nav_msgs/Odometry; `pose` (x, y, z, qx, qy, qz, qw), `twist` (vx, vy, vz, wx, wy, wz), both covariances 0."""
    buf = bytearray(ENCAPSULATION)
    _header(buf, stamp_ns, frame_id)
    _string(buf, child_frame_id)
    _align(buf, 8)
    buf += _POSE.pack(*pose)
    buf += _ZERO_COVARIANCE
    buf += _TWIST.pack(*twist)
    buf += _ZERO_COVARIANCE
    return bytes(buf)


def tf_message(transforms: list[tuple[int, str, str, tuple]]) -> bytes:
    """tf2_msgs/TFMessage of (stamp_ns, parent, child, (x, y, z, qx, qy, qz, qw)) transforms."""
    buf = bytearray(ENCAPSULATION)
    buf += _UINT32.pack(len(transforms))
    for stamp_ns, parent, child, pose in transforms:
        _header(buf, stamp_ns, parent)
        _string(buf, child)
        _align(buf, 8)
        buf += _POSE.pack(*pose)
    return bytes(buf)


def pose_array(stamp_ns: int, frame_id: str, poses: list[tuple]) -> bytes:
    """geometry_msgs/PoseArray of (x, y, z, qx, qy, qz, qw) poses."""
    buf = bytearray(ENCAPSULATION)
    _header(buf, stamp_ns, frame_id)
    _align(buf, 4)
    buf += _UINT32.pack(len(poses))
    if poses:
        _align(buf, 8)
        for pose in poses:
            buf += _POSE.pack(*pose)
    return bytes(buf)


def twist(linear_x: float, angular_z: float) -> bytes:
    """geometry_msgs/Twist of a planar command."""
    return ENCAPSULATION + _TWIST.pack(linear_x, 0.0, 0.0, 0.0, 0.0, angular_z)


def twist_stamped(stamp_ns: int, frame_id: str, linear_x: float, angular_z: float) -> bytes:
    """geometry_msgs/TwistStamped of a planar command."""
    buf = bytearray(ENCAPSULATION)
    _header(buf, stamp_ns, frame_id)
    _align(buf, 8)
    buf += _TWIST.pack(linear_x, 0.0, 0.0, 0.0, 0.0, angular_z)
    return bytes(buf)


def clock(stamp_ns: int) -> bytes:
    """rosgraph_msgs/Clock."""
    return ENCAPSULATION + _TIME.pack(*divmod(int(stamp_ns), _NS_PER_S))
