"""The tf tree of a planar robot: `TfBuffer` resolves frame chains, `TfListener` feeds it from zenoh.

ROS 2 tools put the poses of frames relative to each other on two topics of tf2_msgs/TFMessage:
`/tf` (moving frames, e.g. odom -> base_footprint at the odometry rate) and `/tf_static` (fixed
frames, e.g. base_footprint -> base_link -> base_scan, published once, TRANSIENT_LOCAL so late
joiners get it). Every frame has one parent; a lookup walks both frames up to their common
ancestor and composes the transforms on the way.

What this buffer keeps, and why it is enough for a Turtlebot3 on a floor:
- the latest transform of each (dynamic) child, no history: a lookup answers "now", the way
  `lookupTransform(target, source, TimePointZero)` does; the agent needs a goal in odom, not a
  pose at a past instant;
- planar transforms only (x, y, heading about z): heights are dropped, roll and pitch too (a
  wheeled robot's frames only turn about z; anything else is counted in `tilted`);
- at most `max_frames` frames: a transform naming a new frame beyond that is dropped and counted.
"""

from __future__ import annotations

import logging
import math
import threading
from typing import NamedTuple

import zenoh
from zenoh import ext

from common.transport import in_arrival_order, undeclare
from deploy.ros import messages as ros

log = logging.getLogger(__name__)

MAX_FRAMES = 256  # frames one buffer keeps (a Turtlebot3's tree has a dozen)
TILT_TOLERANCE = 0.05  # [rad] roll or pitch beyond this is counted as a non-planar transform


class Planar(NamedTuple):
    """A planar rigid transform: a point p in the source frame is at R(yaw) p + (x, y) in the target."""

    x: float
    y: float
    yaw: float

    def compose(self, other: Planar) -> Planar:
        """self * other: first `other`, then `self` (target<-mid composed with mid<-source)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Planar(self.x + c * other.x - s * other.y, self.y + s * other.x + c * other.y,
                      _wrap(self.yaw + other.yaw))

    def inverse(self) -> Planar:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Planar(-(c * self.x + s * self.y), s * self.x - c * self.y, _wrap(-self.yaw))


IDENTITY = Planar(0.0, 0.0, 0.0)


class TfError(LookupError):
    """A lookup that the tree cannot answer; the message names the frames and what is missing."""


class TfBuffer:
    """The latest tf tree (static and dynamic transforms), thread-safe.

    >>> tf = TfBuffer()
    >>> tf.add(ros.planar_transform("odom", "base_footprint", 1.0, 0.0, math.pi / 2, 0))
    >>> tf.add(ros.planar_transform("base_footprint", "base_scan", -0.032, 0.0, 0.0, 0), static=True)
    >>> [round(v, 3) for v in tf.lookup_planar("odom", "base_scan")]
    [1.0, -0.032, 1.571]
    """

    def __init__(self, max_frames: int = MAX_FRAMES):
        self.max_frames = max_frames
        self._parent: dict[str, tuple[str, Planar, bool]] = {}  # child -> (parent, pose in the parent, static)
        self._lock = threading.Lock()
        self.dropped = 0  # transforms refused: the buffer is full, or a static frame re-parented by /tf
        self.tilted = 0  # transforms with roll or pitch (their tilt is ignored)

    def add(self, transform: ros.Transform, static: bool = False) -> None:
        """Set `transform.child`'s pose in `transform.parent` (the latest one wins)."""
        if _tilt(transform.rotation) > TILT_TOLERANCE:
            self.tilted += 1
        planar = Planar(transform.translation[0], transform.translation[1], transform.yaw)
        with self._lock:
            known = self._parent.get(transform.child)
            if known is None and len(self._parent) >= self.max_frames:
                self.dropped += 1
                return
            if known is not None and known[2] and not static:
                self.dropped += 1  # /tf may not move a frame /tf_static fixed (tf2 warns the same)
                return
            self._parent[transform.child] = (transform.parent, planar, static)

    def add_message(self, payload: bytes, static: bool = False) -> int:
        """Decode a TFMessage payload and add its transforms; returns how many. RosDecodeError
        propagates for the caller to drop and count."""
        transforms = ros.decode_tf(payload)
        for t in transforms:
            self.add(t, static)
        return len(transforms)

    @property
    def frames(self) -> set[str]:
        with self._lock:
            return set(self._parent) | {parent for parent, *_ in self._parent.values()}

    def parent_of(self, frame: str) -> str | None:
        with self._lock:
            entry = self._parent.get(frame.lstrip("/"))
        return None if entry is None else entry[0]

    def can_transform(self, target: str, source: str) -> bool:
        try:
            self.lookup_planar(target, source)
        except TfError:
            return False
        return True

    def lookup_planar(self, target: str, source: str) -> Planar:
        """The pose of frame `source` in frame `target`: (x, y, yaw) such that a point p given in
        `source` is at R(yaw) p + (x, y) in `target`. TfError when the frames are not connected."""
        target, source = target.strip().lstrip("/"), source.strip().lstrip("/")
        with self._lock:
            up_source = self._chain(source)  # [(frame, transform to its parent)], root last
            up_target = self._chain(target)
        depth_in_source = {frame: i for i, (frame, _) in enumerate(up_source)}
        common = next((j for j, (frame, _) in enumerate(up_target) if frame in depth_in_source), None)
        if common is None:
            raise TfError(self._why(target, source, up_target[-1][0], up_source[-1][0]))
        i = depth_in_source[up_target[common][0]]
        return _up_to(up_target[:common]).inverse().compose(_up_to(up_source[:i]))

    def transform_pose(self, target: str, source: str, x: float, y: float, yaw: float = 0.0) -> Planar:
        """A pose given in frame `source` expressed in frame `target` (e.g. a goal_pose in map -> odom)."""
        return self.lookup_planar(target, source).compose(Planar(x, y, yaw))

    def _chain(self, frame: str) -> list[tuple[str, Planar]]:
        """`frame` and its ancestors, each with the transform to its parent (the root's: identity);
        TfError if the parents loop (bad input: a tree has a root)."""
        chain = []
        while (entry := self._parent.get(frame)) is not None:
            chain.append((frame, entry[1]))
            frame = entry[0]
            if len(chain) > len(self._parent):
                raise TfError(f"the tf parents of {chain[0][0]!r} form a loop through {frame!r}")
        chain.append((frame, IDENTITY))
        return chain

    def _why(self, target: str, source: str, target_root: str, source_root: str) -> str:
        known = sorted(self.frames)
        missing = [f for f in (target, source) if f not in known]
        if missing:
            return (f"no transform from {source!r} to {target!r}: frame {' and '.join(map(repr, missing))} "
                    f"unknown (known frames: {', '.join(known) or 'none yet'})")
        return (f"no transform from {source!r} to {target!r}: they are in two unconnected trees "
                f"(rooted at {source_root!r} and {target_root!r})")


class TfListener:
    """Subscribes `/tf` and `/tf_static` (their keys) and feeds a `TfBuffer`.

    `/tf_static` is TRANSIENT_LOCAL: zenoh-bridge-ros2dds serves it from an advanced publisher's
    cache, so it is read with an advanced subscriber that asks late publishers for their history
    (as the bridge's own route for a TRANSIENT_LOCAL reader does). Malformed messages are dropped
    and counted in `malformed`.
    """

    def __init__(self, session: zenoh.Session, tf_key: str, tf_static_key: str, buffer: TfBuffer | None = None):
        self.buffer = buffer if buffer is not None else TfBuffer()
        self.malformed = 0
        self._tf = session.declare_subscriber(tf_key, in_arrival_order(lambda s: self._on(s, static=False)))
        self._static = ext.declare_advanced_subscriber(
            session, tf_static_key, lambda s: self._on(s, static=True),
            history=ext.HistoryConfig(detect_late_publishers=True))

    def _on(self, sample: zenoh.Sample, static: bool) -> None:
        try:
            self.buffer.add_message(sample.payload.to_bytes(), static)
        except ros.RosDecodeError as e:
            self.malformed += 1
            if self.malformed <= 10 or self.malformed % 1000 == 0:
                log.warning("dropped a malformed %s message (%d so far): %s", "tf_static" if static else "tf",
                            self.malformed, e)

    def close(self) -> None:
        """Undeclare both subscribers (before the session closes: an advanced subscriber with a
        callback would otherwise keep the process alive)."""
        undeclare(self._static, self._tf)


def _up_to(chain: list[tuple[str, Planar]]) -> Planar:
    """The pose of a chain's first frame in the parent of its last: the transforms composed outward."""
    pose = IDENTITY
    for _, to_parent in chain:
        pose = to_parent.compose(pose)
    return pose


def _tilt(q: tuple[float, float, float, float]) -> float:
    """The angle [rad] between the rotated z axis and z: 0 for a pure rotation about z."""
    x, y, _, _ = q
    return 2.0 * math.asin(min(1.0, math.sqrt(x * x + y * y)))


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))
