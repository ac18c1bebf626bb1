"""MCAP recordings of what a robot process carries, in the ROS 2 profile, and readers for them.

`McapRecorder` writes an MCAP file (profile `ros2`) that standard tools open as it is (Foxglove,
the `mcap` CLI, `mcap_ros2.decoder`, rosbag2's MCAP storage):

| what              | schema encoding | schema data                           | message encoding | payload            |
|-------------------|-----------------|---------------------------------------|------------------|--------------------|
| a ROS 2 topic     | `ros2msg`       | the `.msg` text with its dependencies | `cdr`            | CDR bytes as sent  |
| true world state  | `jsonschema`    | a JSON schema                         | `json`           | UTF-8 JSON         |

(CDR bytes as sent: exactly the wire payload, with its 4-byte encapsulation header.)

Schema names are the ROS 2 type names (`sensor_msgs/msg/LaserScan`); the definition text comes from
the rosbags type store (ROS 2 Jazzy), in the rosbag2 format (`====...` separators, `MSG: pkg/Type`).
Topics are ROS names with a leading slash (`/scan`, `/tb3_0/cmd_vel`); a zenoh key maps to `/<key>`.
Times are integer nanoseconds of the *simulated* clock (log time = publish time = the sample's
simulated time), the way rosbag2 records a simulation with `use_sim_time`; the wall clock start of
the recording is in the `arenaz` metadata record.

Reading: `read_recording(path)` yields `RecordedMessage`s decoded with the mcap reader and the
mcap_ros2 decoder (ROS messages) or `json` (JSON channels); `recording_to_transitions(path, layout)`
turns a recording back into (observation, command, next observation) transitions.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from mcap_ros2.decoder import DecoderFactory
from rosbags.typesys import Stores, get_typestore

from common.arena.observation import ObservationLayout, wrap_angle

log = logging.getLogger(__name__)

JSON_TYPE = "json"  # the msgtype the deploy wire uses for its JSON keys (sim/state, ...)
WORLD_SCHEMA = {
    "title": "arenaz world snapshot",
    "description": "ArenaWorld.snapshot(): walls, static obstacles, movers (class, radius, position, velocity), "
                   "robot pose and goal, in the world frame [m, rad], simulated time [s].",
    "type": "object",
}
GENERIC_JSON_SCHEMA = {"type": "object"}


class RecordingError(ValueError):
    """A recording that cannot be written or read as asked; the message says why."""


@lru_cache(maxsize=1)
def _typestore():
    return get_typestore(Stores.ROS2_JAZZY)


@lru_cache(maxsize=64)
def ros2_message_definition(msgtype: str) -> str:
    """The concatenated `.msg` definition of `msgtype` (e.g. `sensor_msgs/msg/LaserScan`) for `ros2msg`."""
    try:
        return _typestore().generate_msgdef(msgtype, ros_version=2)[0]
    except Exception as e:
        raise RecordingError(f"unknown ROS 2 message type {msgtype!r}: {e}") from None


def topic_of_key(key: str) -> str:
    """The ROS topic name of a zenoh key (zenoh-bridge-ros2dds convention): `tb3_0/scan` -> `/tb3_0/scan`."""
    return "/" + key.strip("/")


class McapRecorder:
    """Writes ROS 2 CDR messages and JSON documents into one MCAP file; thread-safe.

    Schemas and channels are registered on first use of a (topic, type). Use as a context manager
    or call `close()`: the summary (index, statistics) is written then, and a file without it is
    still readable but slower to open.

        with McapRecorder("run.mcap") as rec:
            rec.write("/scan", "sensor_msgs/msg/LaserScan", cdr_bytes, stamp_ns)
            rec.write_json("/sim/world", world.snapshot(), stamp_ns)

    `tap(sample)` takes a deploy `WireSample` (`RosWire.taps.append(recorder.tap)`): ROS samples are
    written as CDR under `/<key>`, JSON samples (`msgtype == "json"`) as JSON. Samples that cannot
    be written (bad JSON, unknown type) are dropped and counted in `dropped`; the recorder never raises
    from `tap`.
    """

    def __init__(self, path: str | Path, metadata: dict[str, str] | None = None, compression: str = "zstd"):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression not in kinds:
            raise RecordingError(f"compression must be one of {', '.join(kinds)}, got {compression!r}")
        self._writer = Writer(self._file, compression=kinds[compression])
        self._writer.start(profile="ros2", library="arenaz")
        meta = {"wall_start_ns": str(time.time_ns()), "clock": "simulated"}
        meta.update(metadata or {})
        self._writer.add_metadata("arenaz", meta)
        self._schemas: dict[tuple[str, str], int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._sequence: dict[int, int] = {}
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}
        self.dropped = 0
        self.closed = False

    # ---- writing --------------------------------------------------------------------------
    def write(self, topic: str, ros_type: str, cdr_bytes: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """One ROS 2 message: its CDR bytes exactly as on the wire, under `topic` with type `ros_type`."""
        if len(cdr_bytes) < 4 or cdr_bytes[0] != 0 or cdr_bytes[1] not in (0, 1):
            raise RecordingError(f"{topic}: not a CDR payload (header {bytes(cdr_bytes[:4]).hex()})")
        with self._lock:
            schema_id = self._schema(ros_type, "ros2msg", ros2_message_definition(ros_type))
            channel_id = self._channel(topic, ros_type, "cdr", schema_id)
            self._add(topic, channel_id, bytes(cdr_bytes), log_time_ns, publish_time_ns)

    def write_json(self, topic: str, obj: Any, log_time_ns: int, schema_name: str = "arenaz/json",
                   schema: dict | None = None) -> None:
        """One JSON document (`obj`, or already-encoded JSON bytes) under `topic`."""
        if isinstance(obj, (bytes, bytearray, memoryview)):
            data = bytes(obj)
            json.loads(data)  # refuse what is not JSON: readers would choke on it
        else:
            data = json.dumps(obj, allow_nan=False).encode()
        with self._lock:
            schema_id = self._schema(schema_name, "jsonschema",
                                     json.dumps(schema or GENERIC_JSON_SCHEMA))
            channel_id = self._channel(topic, schema_name, "json", schema_id)
            self._add(topic, channel_id, data, log_time_ns, None)

    def write_world(self, snapshot: dict, log_time_ns: int, topic: str = "/sim/world") -> None:
        """The true world state (`ArenaWorld.snapshot()`), for evaluation and playback."""
        self.write_json(topic, snapshot, log_time_ns, schema_name="arenaz/WorldSnapshot", schema=WORLD_SCHEMA)

    def tap(self, sample) -> None:
        """A `RosWire` tap: record a `WireSample` (key, msgtype, payload, sim_time_ns); never raises."""
        try:
            topic = topic_of_key(sample.key)
            if sample.msgtype == JSON_TYPE:
                self.write_json(topic, bytes(sample.payload), sample.sim_time_ns)
            else:
                self.write(topic, sample.msgtype, sample.payload, sample.sim_time_ns)
        except Exception as e:
            self.dropped += 1
            if self.dropped <= 10 or self.dropped % 1000 == 0:
                log.warning("recording: dropped a sample on %s (%d so far): %s: %s",
                            getattr(sample, "key", "?"), self.dropped, type(e).__name__, e)

    def _schema(self, name: str, encoding: str, text: str) -> int:
        key = (name, encoding)
        if key not in self._schemas:
            self._schemas[key] = self._writer.register_schema(name=name, encoding=encoding, data=text.encode())
        return self._schemas[key]

    def _channel(self, topic: str, type_name: str, encoding: str, schema_id: int) -> int:
        key = (topic, type_name)
        if key not in self._channels:
            if any(t == topic for t, _ in self._channels):
                raise RecordingError(f"topic {topic} already carries another type than {type_name}")
            self._channels[key] = self._writer.register_channel(topic=topic, message_encoding=encoding,
                                                                schema_id=schema_id)
        return self._channels[key]

    def _add(self, topic: str, channel_id: int, data: bytes, log_time_ns: int, publish_time_ns: int | None) -> None:
        if self.closed:
            raise RecordingError(f"recording {self.path} is closed")
        if log_time_ns < 0:
            raise RecordingError(f"{topic}: negative time {log_time_ns}")
        seq = self._sequence.get(channel_id, 0)
        self._sequence[channel_id] = seq + 1
        self._writer.add_message(channel_id=channel_id, log_time=int(log_time_ns), data=data,
                                 publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
                                 sequence=seq)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def close(self) -> None:
        """Write the summary and close the file (idempotent)."""
        with self._lock:
            if self.closed:
                return
            self.closed = True
            try:
                self._writer.finish()
            finally:
                self._file.close()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---- reading --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RecordedMessage:
    topic: str
    msgtype: str  # the schema name: a ROS 2 type, or arenaz/... for JSON channels
    log_time_ns: int
    message: Any  # a decoded ROS message (mcap_ros2 dynamic type) or the parsed JSON value
    data: bytes  # the raw payload as recorded


def read_recording(path: str | Path, topics: list[str] | None = None) -> Iterator[RecordedMessage]:
    """Every message of an MCAP recording in log-time order, decoded (ROS 2 CDR or JSON)."""
    factory = DecoderFactory()
    decoders: dict[int, Any] = {}
    try:
        f = open(path, "rb")  # noqa: SIM115 - closed in finally, the generator may be abandoned
    except OSError as e:
        raise RecordingError(f"cannot open recording {path}: {e}") from None
    try:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True):
            if channel.message_encoding == "json":
                decoded = json.loads(message.data)
            else:
                if channel.id not in decoders:
                    decoder = factory.decoder_for(channel.message_encoding, schema)
                    if decoder is None:
                        schema_encoding = schema.encoding if schema else None
                        raise RecordingError(f"{channel.topic}: no decoder for encoding "
                                             f"{channel.message_encoding!r} / schema {schema_encoding}")
                    decoders[channel.id] = decoder
                decoded = decoders[channel.id](message.data)
            yield RecordedMessage(channel.topic, schema.name if schema else "", message.log_time, decoded,
                                  bytes(message.data))
    finally:
        f.close()


def message_counts(path: str | Path) -> dict[str, int]:
    """Messages per topic, from the recording's statistics (no decoding)."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None or summary.statistics is None:
        raise RecordingError(f"{path} has no summary (not closed properly?)")
    return {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}


# ---- transitions ----------------------------------------------------------------------------------
def _stamp(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def recording_to_transitions(path: str | Path, layout: ObservationLayout, namespace: str = "",
                             robot_radius: float = 0.11, human_radius: float = 0.2,
                             other_robot_radius: float = 0.11,
                             detection_timeout_s: float = 1.0) -> dict[str, np.ndarray]:
    """Turn a bridge recording into (obs, action (v, w), next_obs) transitions for offline analysis.

    Semantics (the same as the deployed agent's observation packer, `deploy/packer.py`):
    - One observation per LaserScan on `[ns/]scan` (the control instants the robot's sensors set),
      packed with `layout.pack`: NaN/inf ranges read range_max, all ranges clipped to
      [range_min, range_max] of the scan message.
    - Goal distance/angle: the latest goal marker (`[ns/]marker/goal`, PointStamped, robot frame) at or
      before the scan, stored in the odom frame with the odometry pose of that moment and re-projected
      with the latest odometry (`[ns/]odom`) - so it stays current between marker dropouts. Scans before
      the first marker and odometry are skipped.
    - Semantic inputs (if the layout has them): the nearest detection in `[ns/]detections/humans` and
      `.../robots` (PoseArray, robot frame) no older than `detection_timeout_s`, as (distance minus
      both radii, angle); nothing seen reads NO_DETECTION_DISTANCE, 0.
    - action (v, w): the first velocity command on `[ns/]cmd_vel` (Twist or TwistStamped) logged at or
      after the scan and before the next scan - the agent's answer to that observation. Scans with no
      command in their interval give no transition (`skipped_no_command` counts them).
    - next_obs: the observation of the next scan.

    Returns a dict of arrays: obs (K, D) float32, action (K, 2) float32 [v, w], next_obs (K, D) float32,
    time_ns (K,) int64 (the scan's time), next_time_ns (K,) int64, and skipped_no_command (an int array
    of one element).
    """
    ns = namespace.strip("/")
    prefix = f"/{ns}/" if ns else "/"
    t_scan, t_odom, t_goal = prefix + "scan", prefix + "odom", prefix + "marker/goal"
    t_cmd, t_hum, t_rob = prefix + "cmd_vel", prefix + "detections/humans", prefix + "detections/robots"
    radius = {"human": human_radius, "robot": other_robot_radius}
    timeout_ns = int(detection_timeout_s * 1e9)

    odom: tuple[float, float, float] | None = None
    goal_odom: tuple[float, float] | None = None
    detections: dict[str, tuple[int, np.ndarray]] = {}
    frames: list[tuple[int, np.ndarray]] = []  # (scan time, obs)
    commands: list[tuple[int, float, float]] = []

    for m in read_recording(path, topics=[t_scan, t_odom, t_goal, t_cmd, t_hum, t_rob]):
        msg = m.message
        if m.topic == t_odom:
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            odom = (float(p.x), float(p.y), _yaw(q))
        elif m.topic == t_goal:
            if odom is not None:
                x, y, th = odom
                c, s = math.cos(th), math.sin(th)
                gx, gy = float(msg.point.x), float(msg.point.y)
                goal_odom = (x + c * gx - s * gy, y + s * gx + c * gy)
        elif m.topic in (t_hum, t_rob):
            xy = np.array([[p.position.x, p.position.y] for p in msg.poses], dtype=np.float64).reshape(-1, 2)
            detections["human" if m.topic == t_hum else "robot"] = (m.log_time_ns, xy)
        elif m.topic == t_cmd:
            twist = msg.twist if hasattr(msg, "twist") else msg
            commands.append((m.log_time_ns, float(twist.linear.x), float(twist.angular.z)))
        elif m.topic == t_scan:
            if odom is None or goal_odom is None:
                continue
            ranges = np.asarray(msg.ranges, dtype=np.float32)
            if ranges.shape[0] != layout.num_beams:
                raise RecordingError(f"{t_scan} has {ranges.shape[0]} beams, the layout needs {layout.num_beams}")
            ranges = np.nan_to_num(ranges, nan=msg.range_max, posinf=msg.range_max, neginf=msg.range_max)
            ranges = np.clip(ranges, msg.range_min, msg.range_max)
            x, y, th = odom
            dx, dy = goal_odom[0] - x, goal_odom[1] - y
            goal_distance = math.hypot(dx, dy)
            goal_angle = float(wrap_angle(math.atan2(dy, dx) - th))
            semantic = {}
            for cls in ("human", "robot"):
                stamp, xy = detections.get(cls, (None, None))
                if stamp is None or len(xy) == 0 or m.log_time_ns - stamp > timeout_ns:
                    semantic[cls] = None
                    continue
                d = np.hypot(xy[:, 0], xy[:, 1])
                i = int(np.argmin(d))
                semantic[cls] = (float(d[i]) - robot_radius - radius[cls], float(math.atan2(xy[i, 1], xy[i, 0])))
            obs = layout.pack(ranges, goal_distance, goal_angle, semantic["human"], semantic["robot"])
            frames.append((m.log_time_ns, obs))

    cmd_times = np.array([c[0] for c in commands], dtype=np.int64)
    out_obs, out_next, out_act, out_t, out_nt = [], [], [], [], []
    skipped = 0
    for k in range(len(frames) - 1):
        t0, t1 = frames[k][0], frames[k + 1][0]
        i = int(np.searchsorted(cmd_times, t0, side="left"))
        if i >= len(commands) or commands[i][0] >= t1:
            skipped += 1
            continue
        out_obs.append(frames[k][1])
        out_next.append(frames[k + 1][1])
        out_act.append(commands[i][1:])
        out_t.append(t0)
        out_nt.append(t1)
    d = layout.size
    return {
        "obs": np.asarray(out_obs, dtype=np.float32).reshape(-1, d),
        "action": np.asarray(out_act, dtype=np.float32).reshape(-1, 2),
        "next_obs": np.asarray(out_next, dtype=np.float32).reshape(-1, d),
        "time_ns": np.asarray(out_t, dtype=np.int64),
        "next_time_ns": np.asarray(out_nt, dtype=np.int64),
        "skipped_no_command": np.array([skipped], dtype=np.int64),
    }
