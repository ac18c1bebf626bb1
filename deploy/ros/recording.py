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
turns a recording back into (observation, command, next observation) transitions, packed by the
deployed agent's own `deploy.control.packer.ObservationPacker`.
"""

from __future__ import annotations

import json
import logging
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

from common.arena.observation import ObservationLayout
from deploy.control.packer import ObservationPacker, PackerError
from deploy.ros import messages as ros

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


@lru_cache(maxsize=64)
def ros2_message_definition(msgtype: str) -> str:
    """The concatenated `.msg` definition of `msgtype` (e.g. `sensor_msgs/msg/LaserScan`) for `ros2msg`."""
    try:
        return ros.typestore().generate_msgdef(msgtype, ros_version=2)[0]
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


def read_recording(path: str | Path, topics: list[str] | None = None, decode: bool = True
                   ) -> Iterator[RecordedMessage]:
    """Every message of an MCAP recording in log-time order, decoded (ROS 2 CDR or JSON).

    With `decode=False` only the raw payloads come back (`message` is None): for callers that decode
    with `deploy.ros.messages` themselves.
    """
    factory = DecoderFactory()
    decoders: dict[int, Any] = {}
    try:
        f = open(path, "rb")  # noqa: SIM115 - closed in finally, the generator may be abandoned
    except OSError as e:
        raise RecordingError(f"cannot open recording {path}: {e}") from None
    try:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True):
            if not decode:
                decoded = None
            elif channel.message_encoding == "json":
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
def recording_to_transitions(path: str | Path, layout: ObservationLayout, namespace: str = "",
                             range_min: float | None = None, range_max: float | None = None,
                             robot_radius: float = 0.11, human_radius: float = 0.2,
                             other_robot_radius: float = 0.11,
                             detection_timeout_s: float = 1.0) -> dict[str, np.ndarray]:
    """Turn a bridge recording into (obs, action (v, w), next_obs) transitions for offline analysis.

    The observations are made by the deployed agent's `deploy.control.packer.ObservationPacker`, fed with the
    recorded messages in log-time order, decoded by `deploy.ros.messages` as the agent decodes them:
    - one observation per LaserScan on `[ns/]scan` (the control instants the robot's sensors set),
      `packer.observation(scan log time)`: laser mapping, the goal from the last marker
      (`[ns/]marker/goal`) carried forward by odometry (`[ns/]odom`), the nearest detections of
      `[ns/]detections/{humans,robots}`. Scans before the packer is ready (no odometry or goal marker
      yet) give no observation;
    - action (v, w): the first velocity command on `[ns/]cmd_vel` (Twist or TwistStamped) logged at or
      after the scan and before the next scan - the agent's answer to that observation. Scans with no
      command in their interval give no transition (`skipped_no_command` counts them);
    - next_obs: the observation of the next scan.

    `range_min`/`range_max` are the packer's clipping limits (the agent uses `arena.range_min/max`);
    None takes them from the first scan message. Messages the packer or the decoder refuses (wrong
    beam count or frame, bad CDR) are dropped and counted in `rejected`.

    Returns a dict of arrays: obs (K, D) float32, action (K, 2) float32 [v, w], next_obs (K, D) float32,
    time_ns (K,) int64 (the scan's time), next_time_ns (K,) int64, and skipped_no_command, rejected
    (int arrays of one element).
    """
    def make_packer(lo: float, hi: float) -> ObservationPacker:
        return ObservationPacker(layout, lo, hi, robot_radius, human_radius, other_robot_radius,
                                 detection_timeout_s)

    frames, commands, rejected = _observations_and_commands(path, namespace, make_packer, range_min, range_max)
    return _transitions(frames, commands, layout.size, rejected)


def _observations_and_commands(path: str | Path, namespace: str, make_packer, range_min: float | None,
                               range_max: float | None) -> tuple[list[tuple[int, np.ndarray]],
                                                                 list[tuple[int, float, float]], int]:
    """The recording's observations (one per scan, once the packer is ready), its velocity commands
    (log time, v, w), and the number of messages refused, in log-time order."""
    ns = namespace.strip("/")
    prefix = f"/{ns}/" if ns else "/"
    t_scan, t_odom, t_goal = prefix + "scan", prefix + "odom", prefix + "marker/goal"
    t_cmd, t_hum, t_rob = prefix + "cmd_vel", prefix + "detections/humans", prefix + "detections/robots"
    inputs = {
        t_odom: (ros.decode_odometry, lambda p, m: p.on_odom(m)),
        t_goal: (ros.decode_point, lambda p, m: p.on_goal(m)),
        t_hum: (ros.decode_pose_array, lambda p, m: p.on_detections("human", m)),
        t_rob: (ros.decode_pose_array, lambda p, m: p.on_detections("robot", m)),
    }
    cmd_kinds = {ros.TWIST: "Twist", ros.TWIST_STAMPED: "TwistStamped"}

    packer: ObservationPacker | None = None
    pending: list[tuple[str, int, object]] = []  # inputs before the first scan (which fixes the range limits)
    frames: list[tuple[int, np.ndarray]] = []  # (scan time, obs)
    commands: list[tuple[int, float, float]] = []
    rejected = 0

    def drop(topic: str, time_ns: int, error: Exception) -> None:
        nonlocal rejected
        rejected += 1
        if rejected <= 10:
            log.warning("recording_to_transitions: dropped a message on %s at %d ns: %s", topic, time_ns, error)

    if range_min is not None and range_max is not None:
        packer = make_packer(range_min, range_max)

    for m in read_recording(path, topics=[t_scan, t_odom, t_goal, t_cmd, t_hum, t_rob], decode=False):
        try:
            if m.topic == t_cmd:
                kind = cmd_kinds.get(m.msgtype)
                if kind is None:
                    raise ros.RosDecodeError(f"{t_cmd} carries {m.msgtype}, not a Twist or TwistStamped")
                cmd = ros.decode_cmd_vel(m.data, kind)
                commands.append((m.log_time_ns, cmd.v, cmd.w))
            elif m.topic == t_scan:
                scan = ros.decode_scan(m.data)
                if packer is None:
                    packer = make_packer(scan.range_min if range_min is None else range_min,
                                         scan.range_max if range_max is None else range_max)
                    for topic, time_ns, msg in pending:
                        try:
                            _feed(packer, inputs[topic][1], msg)
                        except PackerError as e:
                            drop(topic, time_ns, e)
                    pending.clear()
                packer.on_scan(scan)
                if packer.ready:
                    frames.append((m.log_time_ns, packer.observation(m.log_time_ns)))
            else:
                decode, apply = inputs[m.topic]
                msg = decode(m.data)
                if packer is None:
                    pending.append((m.topic, m.log_time_ns, msg))
                else:
                    _feed(packer, apply, msg)
        except (ros.RosDecodeError, PackerError) as e:
            drop(m.topic, m.log_time_ns, e)
    return frames, commands, rejected


def _transitions(frames: list[tuple[int, np.ndarray]], commands: list[tuple[int, float, float]], d: int,
                 rejected: int) -> dict[str, np.ndarray]:
    """Pair each observation with the first command in its interval and the next observation."""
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
    return {
        "obs": np.asarray(out_obs, dtype=np.float32).reshape(-1, d),
        "action": np.asarray(out_act, dtype=np.float32).reshape(-1, 2),
        "next_obs": np.asarray(out_next, dtype=np.float32).reshape(-1, d),
        "time_ns": np.asarray(out_t, dtype=np.int64),
        "next_time_ns": np.asarray(out_nt, dtype=np.int64),
        "skipped_no_command": np.array([skipped], dtype=np.int64),
        "rejected": np.array([rejected], dtype=np.int64),
    }


def _feed(packer: ObservationPacker, apply, msg) -> None:
    """One input into the packer; a goal marker before any odometry is not an error here (the agent
    would not have seen it either), it is simply not anchored."""
    try:
        apply(packer, msg)
    except PackerError:
        if isinstance(msg, ros.Point) and packer.odom is None:
            return
        raise


# ---- splitting ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Span:
    """A part of a recording: the messages with `start_ns < log time <= end_ns` go to `path`."""

    path: Path
    start_ns: int
    end_ns: int
    metadata: dict[str, str] | None = None


def split_recording(source: str | Path, spans: list[Span], compression: str = "zstd") -> list[dict[str, int]]:
    """Copy parts of a recording into files of their own (one per evaluation run, say).

    Schemas, channels and payloads are copied as they are (the ROS 2 profile, `ros2msg`/`cdr` and
    `jsonschema`/`json` stay what they were); each file gets the source's `arenaz` metadata plus the
    span's. Spans are in time order and do not overlap. Returns the messages per topic of each file.
    """
    spans = sorted(spans, key=lambda s: s.start_ns)
    for a, b in zip(spans, spans[1:], strict=False):
        if b.start_ns < a.end_ns:
            raise RecordingError(f"spans overlap: {a.path} ends at {a.end_ns} ns, {b.path} starts at {b.start_ns} ns")
    kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
    counts: list[dict[str, int]] = [{} for _ in spans]
    try:
        f = open(source, "rb")  # noqa: SIM115 - closed in finally
    except OSError as e:
        raise RecordingError(f"cannot open recording {source}: {e}") from None
    try:
        reader = make_reader(f)
        meta = {}
        for record in reader.iter_metadata():
            if record.name == "arenaz":
                meta = dict(record.metadata)
        kind = kinds.get(compression, CompressionType.ZSTD)
        written: set[int] = set()
        k = 0
        out = None
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            while k < len(spans) and message.log_time > spans[k].end_ns:
                if out is not None:
                    out.close()
                    out = None
                k += 1
            if k == len(spans):
                break
            if message.log_time <= spans[k].start_ns:
                continue
            if out is None:
                out = _SpanWriter(spans[k], meta, kind)
                written.add(k)
            out.add(schema, channel, message)
            counts[k][channel.topic] = counts[k].get(channel.topic, 0) + 1
        if out is not None:
            out.close()
        for i in set(range(len(spans))) - written:  # a span without messages still gets its (empty) file
            _SpanWriter(spans[i], meta, kind).close()
    finally:
        f.close()
    return counts


class _SpanWriter:
    """One output file of `split_recording`: registers the source's schemas and channels on first use."""

    def __init__(self, span: Span, meta: dict[str, str], compression):
        span.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(span.path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._file, compression=compression)
        self._writer.start(profile="ros2", library="arenaz")
        self._writer.add_metadata("arenaz", {**meta, **(span.metadata or {}), "span_start_ns": str(span.start_ns),
                                             "span_end_ns": str(span.end_ns)})
        self._schemas: dict[int, int] = {}
        self._channels: dict[int, int] = {}

    def add(self, schema, channel, message) -> None:
        if channel.id not in self._channels:
            schema_id = 0
            if schema is not None:
                if schema.id not in self._schemas:
                    self._schemas[schema.id] = self._writer.register_schema(schema.name, schema.encoding, schema.data)
                schema_id = self._schemas[schema.id]
            self._channels[channel.id] = self._writer.register_channel(channel.topic, channel.message_encoding,
                                                                      schema_id, dict(channel.metadata))
        self._writer.add_message(self._channels[channel.id], message.log_time, message.data, message.publish_time,
                                 message.sequence)

    def close(self) -> None:
        try:
            self._writer.finish()
        finally:
            self._file.close()
