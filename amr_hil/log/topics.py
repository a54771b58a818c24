"""The run log's topics: names, schemas, encodings and the one builder of each topic's message.

The program hands every record to the writer as a plain dict (the *message*), built here:
``pose_in_frame`` (/truth, /odom), ``path_poses`` (/path), ``wheels_command``, ``wheels_encoder``,
``board_status``, ``loop_timing``, ``link``, ``event`` (/events); /controller is
``ControllerRecord.to_message`` (tracker.py). The JSON Schema (draft 2020-12) in ``SCHEMAS``
describes each dict, with units in the field names (``*_m``, ``*_mps``, ``*_s``) and in every
description.

On disk (schema version 2) the Foxglove well-known topics are protobuf, so Foxglove's 3D and Log
panels and rerun's MCAP importer read them without amr-hil: /truth and /odom are
``foxglove.PoseInFrame``, /path (the path's motions, once at the start) ``foxglove.PosesInFrame``
and /events ``foxglove.Log``; their schema records are the ``FileDescriptorSet`` of Foxglove's own
``foxglove-schemas-protobuf`` classes. An event is the Log's text ``EVENT t=T key=VALUE ...``
(values in JSON), so the fields survive the round trip. The other topics are JSON with the JSON
Schema as their schema record. Version 1 logs (every topic JSON, /truth and /odom as JSON
PoseInFrame, /events as JSON objects, log times on the run clock) are read the same way.

Times: ``log_time`` (and the Foxglove ``timestamp``) are Unix ns, the run's wall-clock start
(metadata ``clock.start_unix_ns``) plus the run clock; every JSON message and every event keep
the run clock's ``t`` [s].

Every channel carries ``{"amr_hil_schema_version": "2"}`` in its channel metadata; custom schemas
also name the version in ``$id``.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from mcap_protobuf.schema import build_file_descriptor_set

SCHEMA_VERSION = "2"
READABLE_VERSIONS = ("1", "2")
"""Schema versions this reader understands: 1 (all JSON, run-clock log times) and 2."""
SCHEMA_VERSION_KEY = "amr_hil_schema_version"
JSON = "json"
PROTOBUF = "protobuf"
JSON_SCHEMA = "jsonschema"
FRAME_ID = "world"
DRAFT = "https://json-schema.org/draft/2020-12/schema"
LOG_NAME = "amr_hil"
"""``foxglove.Log.name`` of the /events records."""

TRUTH = "/truth"
ODOM = "/odom"
PATH = "/path"
CONTROLLER = "/controller"
WHEELS_COMMAND = "/wheels/command"
WHEELS_ENCODER = "/wheels/encoder"
BOARD_STATUS = "/board/status"
LOOP_TIMING = "/loop/timing"
LINK = "/link"
EVENTS = "/events"

# Metadata record names.
META_CONFIG = "config"
META_PATH = "path"
META_VERSIONS = "versions"
META_LOG_STATS = "log_stats"
META_CLOCK = "clock"
"""Metadata ``clock``: ``start_unix_ns``, the Unix time [ns] of run-clock 0 (absent: 0)."""

POSE_IN_FRAME = "foxglove.PoseInFrame"
POSES_IN_FRAME = "foxglove.PosesInFrame"
FOXGLOVE_LOG = "foxglove.Log"


def _num(description: str) -> dict[str, Any]:
    return {"type": "number", "description": description}


def _int(description: str, **bounds: int) -> dict[str, Any]:
    return {"type": "integer", "description": description, **bounds}


_T = _num("run clock at this record [s]; log_time is clock.start_unix_ns plus this")

_POSE_IN_FRAME: dict[str, Any] = {
    "$schema": DRAFT,
    "$comment": "Foxglove well-known schema foxglove.PoseInFrame (foxglove/schemas, jsonschema)",
    "title": POSE_IN_FRAME,
    "description": "A timestamped pose for an object or reference frame in 3D space",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "title": "time",
            "description": "Timestamp of pose (Unix time, the record's log_time: sec + nsec)",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
            },
        },
        "frame_id": {
            "type": "string",
            "description": "Frame of reference for pose position and orientation ('world')",
        },
        "pose": {
            "title": "foxglove.Pose",
            "description": "Pose in 3D space",
            "type": "object",
            "properties": {
                "position": {
                    "title": "foxglove.Vector3",
                    "description": "Point denoting position in 3D space [m]",
                    "type": "object",
                    "properties": {
                        "x": _num("x coordinate length [m]"),
                        "y": _num("y coordinate length [m]"),
                        "z": _num("z coordinate length [m]; always 0"),
                    },
                    "required": ["x", "y", "z"],
                },
                "orientation": {
                    "title": "foxglove.Quaternion",
                    "description": "Quaternion denoting orientation in 3D space (yaw about +z)",
                    "type": "object",
                    "properties": {
                        "x": _num("x value"),
                        "y": _num("y value"),
                        "z": _num("z value: sin(theta / 2)"),
                        "w": _num("w value: cos(theta / 2)"),
                    },
                    "required": ["x", "y", "z", "w"],
                },
            },
            "required": ["position", "orientation"],
        },
    },
    "required": ["timestamp", "frame_id", "pose"],
}


_POSES_IN_FRAME: dict[str, Any] = {
    "$schema": DRAFT,
    "$comment": "Foxglove well-known schema foxglove.PosesInFrame (foxglove/schemas, jsonschema)",
    "title": POSES_IN_FRAME,
    "description": "An array of timestamped poses for an object or reference frame in 3D space",
    "type": "object",
    "properties": {
        "timestamp": _POSE_IN_FRAME["properties"]["timestamp"],
        "frame_id": _POSE_IN_FRAME["properties"]["frame_id"],
        "poses": {
            "type": "array",
            "items": _POSE_IN_FRAME["properties"]["pose"],
            "description": "Poses in 3D space: the path's motions in order (motion 0 first)",
        },
    },
    "required": ["timestamp", "frame_id", "poses"],
}


def _custom(name: str, description: str, props: dict[str, Any], required: list[str]) -> dict:
    return {
        "$schema": DRAFT,
        "$id": f"amr_hil.{name}/v{SCHEMA_VERSION}",
        "title": f"amr_hil.{name}",
        "description": description,
        "type": "object",
        "properties": props,
        "required": required,
        "additionalProperties": True,
    }


_CONTROLLER = _custom(
    "Controller",
    "One step of the posture controller and ordered-motion tracker (paper sec. 2.1-2.2). "
    "Extra fields (e.g. profile state) may follow the required ones.",
    {
        "t": _T,
        "xe": _num("posture error along the target's x axis, eq. (4) [m]"),
        "ye": _num("posture error along the target's y axis, eq. (4) [m]"),
        "theta_e": _num("heading error, eq. (4), wrapped to (-pi, pi] [rad]"),
        "a": _num("distance to the target, eq. (8) [m]"),
        "alpha": _num("bearing of the target from the heading, eq. (9), (-pi, pi] [rad]"),
        "b1": _num("coefficient b1 of eq. (13) [-]"),
        "b2": _num("coefficient b2 of eq. (14) [1/m]"),
        "v": _num("tangent speed command [m/s]"),
        "omega": _num("angular speed command, counter-clockwise positive [rad/s]"),
        "target": _int("0-based index of the current motion in the path file", minimum=0),
    },
    ["t", "xe", "ye", "theta_e", "a", "alpha", "b1", "b2", "v", "omega", "target"],
)

_WHEELS_COMMAND = _custom(
    "WheelsCommand",
    "Wheel rim speeds sent to the board after the limits, and the LM629 velocity words.",
    {
        "t": _T,
        "v_left_mps": _num("left wheel rim speed command, forward positive [m/s]"),
        "v_right_mps": _num("right wheel rim speed command, forward positive [m/s]"),
        "axis0_velocity_word": _int(
            "LM629 velocity word of board axis 0, signed 16.16 counts/sample (board runs only)"
        ),
        "axis1_velocity_word": _int(
            "LM629 velocity word of board axis 1, signed 16.16 counts/sample (board runs only)"
        ),
    },
    ["t", "v_left_mps", "v_right_mps"],
)

_WHEELS_ENCODER = _custom(
    "WheelsEncoder",
    "Encoder positions read from the board, already mapped to left/right (sign included).",
    {
        "t": _T,
        "left_counts": _int("left wheel encoder position, 32-bit, forward positive [counts]"),
        "right_counts": _int("right wheel encoder position, 32-bit, forward positive [counts]"),
        "board_time_us": _int("board timestamp of the reading [us]", minimum=0),
    },
    ["t", "left_counts", "right_counts", "board_time_us"],
)

_BOARD_STATUS = _custom(
    "BoardStatus",
    "LM629 status bytes of both wheels and the board's own flags, raw and decoded.",
    {
        "t": _T,
        "left_status": _int("LM629 status byte of the left wheel's chip", minimum=0, maximum=255),
        "right_status": _int("LM629 status byte of the right wheel's chip", minimum=0, maximum=255),
        "board_flags": _int("board flag bits (docs/protocol.md)", minimum=0),
        "flags": {
            "type": "array",
            "items": {"type": "string"},
            "description": "names of the set bits, e.g. 'left.position_error', 'watchdog'",
        },
    },
    ["t", "left_status", "right_status", "board_flags", "flags"],
)

_LOOP_TIMING = _custom(
    "LoopTiming",
    "Timing of one control cycle.",
    {
        "t": _T,
        "period_s": _num("time since the previous cycle started [s]"),
        "compute_s": _num("odometry + controller + limits time of this cycle [s]"),
        "round_trip_s": _num("board exchange (request to reply) time of this cycle [s]"),
        "deadline_miss": {"type": "boolean", "description": "this cycle overran its deadline"},
        "cycle": _int("cycle number from 0", minimum=0),
    },
    ["t", "period_s", "compute_s", "round_trip_s", "deadline_miss"],
)

_LINK = _custom(
    "Link",
    "Cumulative statistics of the board link since the run started.",
    {
        "t": _T,
        "frames_sent": _int("frames sent [-]", minimum=0),
        "frames_received": _int("valid frames received [-]", minimum=0),
        "bytes_sent": _int("bytes sent [B]", minimum=0),
        "bytes_received": _int("bytes received [B]", minimum=0),
        "crc_errors": _int("frames dropped for a bad CRC [-]", minimum=0),
        "timeouts": _int("replies not received in board.reply_timeout_s [-]", minimum=0),
        "retries": _int("requests sent again [-]", minimum=0),
    },
    ["t"],
)

_EVENTS = _custom(
    "Event",
    "Discrete events of the run: start, motion reached, fault, end (with the reason), log closed.",
    {
        "t": _T,
        "event": {
            "type": "string",
            "enum": ["start", "motion_reached", "stopping", "fault", "end", "log_closed"],
            "description": "what happened",
        },
        "reason": {
            "type": "string",
            "description": "why: e.g. 'path_complete', 'duration', 'interrupted', 'link_fault'",
        },
        "detail": {
            "type": "string",
            "description": "'end' other than at the path's end: the stop's message",
        },
        "target": _int("motion index, for 'motion_reached'", minimum=0),
        "a": _num("'motion_reached' (sim): distance to the motion when it was reached [m]"),
        "dropped": _int("'log_closed': records dropped because the queue was full", minimum=0),
        "messages": _int("'log_closed': records written", minimum=0),
        "left_counts": _int("'start': the left encoder reading odometry starts from [counts]"),
        "right_counts": _int("'start': the right encoder reading odometry starts from [counts]"),
    },
    ["t", "event"],
)
_EVENTS["additionalProperties"] = {"type": ["number", "integer", "string", "boolean"]}
"""An event's fields are flat values: they are written as ``key=VALUE`` in a foxglove.Log."""

SCHEMAS: dict[str, dict[str, Any]] = {
    TRUTH: _POSE_IN_FRAME,
    ODOM: _POSE_IN_FRAME,
    PATH: _POSES_IN_FRAME,
    CONTROLLER: _CONTROLLER,
    WHEELS_COMMAND: _WHEELS_COMMAND,
    WHEELS_ENCODER: _WHEELS_ENCODER,
    BOARD_STATUS: _BOARD_STATUS,
    LOOP_TIMING: _LOOP_TIMING,
    LINK: _LINK,
    EVENTS: _EVENTS,
}
"""The JSON Schema of each topic's message as the program builds it (a dict)."""
TOPICS: tuple[str, ...] = tuple(SCHEMAS)
_PROTOBUF_CLASSES: dict[str, Any] = {TRUTH: PoseInFrame, ODOM: PoseInFrame, PATH: PosesInFrame,
                                     EVENTS: Log}  # fmt: skip


def message_encoding(topic: str) -> str:
    """``protobuf`` for the Foxglove well-known topics, ``json`` for the others."""
    return PROTOBUF if topic in _PROTOBUF_CLASSES else JSON


def schema_name(topic: str) -> str:
    """The MCAP schema name of a topic (``foxglove.PoseInFrame``, ``amr_hil.Controller``, ...)."""
    cls = _PROTOBUF_CLASSES.get(topic)
    return str(SCHEMAS[topic]["title"]) if cls is None else str(cls.DESCRIPTOR.full_name)


def schema_encoding(topic: str) -> str:
    return PROTOBUF if topic in _PROTOBUF_CLASSES else JSON_SCHEMA


def schema_bytes(topic: str) -> bytes:
    """The schema record's data: Foxglove's FileDescriptorSet, or the topic's JSON Schema."""
    cls = _PROTOBUF_CLASSES.get(topic)
    if cls is not None:
        return bytes(build_file_descriptor_set(cls).SerializeToString())
    return json.dumps(SCHEMAS[topic], indent=1, sort_keys=False).encode()


# -- builders: the one place each topic's message is made ------------------------------------


def _stamp(stamp_ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _pose(x: float, y: float, theta: float) -> dict[str, Any]:
    half = 0.5 * theta
    return {
        "position": {"x": x, "y": y, "z": 0.0},
        "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(half), "w": math.cos(half)},
    }


def pose_in_frame(stamp_ns: int, x: float, y: float, theta: float) -> dict[str, Any]:
    """/truth, /odom: a ``foxglove.PoseInFrame`` of a planar pose (x, y [m], theta [rad], CCW,
    about +z, REP-103) in frame ``world``, stamped ``stamp_ns`` (the record's log time)."""
    return {"timestamp": _stamp(stamp_ns), "frame_id": FRAME_ID, "pose": _pose(x, y, theta)}


def path_poses(stamp_ns: int, motions: Iterable[tuple[float, float, float]]) -> dict[str, Any]:
    """/path: the motions' (x, y, theta) as a ``foxglove.PosesInFrame`` (drawn as arrows)."""
    poses = [_pose(x, y, theta) for x, y, theta in motions]
    return {"timestamp": _stamp(stamp_ns), "frame_id": FRAME_ID, "poses": poses}


class VelocityWords(Protocol):
    """``amr_hil_drivers.units.WheelUnits``: rim speed -> LM629 velocity word."""

    def velocity_word(self, rim_mps: float) -> int: ...


class AxisMap(Protocol):
    """``amr_hil_drivers.units.WheelMap``: (left, right) -> (axis 0, axis 1)."""

    def to_axes(self, left: int, right: int) -> tuple[int, int]: ...


def wheels_command(
    t_s: float,
    left_mps: float,
    right_mps: float,
    words: tuple[VelocityWords, VelocityWords, AxisMap] | None = None,
) -> dict[str, Any]:
    """/wheels/command: the rim speeds sent, and with ``words=(left units, right units,
    wheel_map)`` (a board run) the LM629 velocity word of each board axis, as ``Board.cycle``
    makes them (each wheel's word from its own units, then mapped to the axes)."""
    out: dict[str, Any] = {"t": t_s, "v_left_mps": left_mps, "v_right_mps": right_mps}
    if words is not None:
        left_units, right_units, wheel_map = words
        word0, word1 = wheel_map.to_axes(
            left_units.velocity_word(left_mps), right_units.velocity_word(right_mps)
        )
        out["axis0_velocity_word"] = word0
        out["axis1_velocity_word"] = word1
    return out


def wheels_encoder(
    t_s: float, left_counts: int, right_counts: int, board_time_us: int
) -> dict[str, Any]:
    """/wheels/encoder: forward-positive 32-bit counts and the board time of the reading."""
    return {
        "t": t_s,
        "left_counts": left_counts,
        "right_counts": right_counts,
        "board_time_us": board_time_us,
    }


def board_status(
    t_s: float, left_status: int, right_status: int, board_flags: int, flags: list[str]
) -> dict[str, Any]:
    """/board/status: both LM629 status bytes, the board flags, and the set bits' names."""
    return {
        "t": t_s,
        "left_status": left_status,
        "right_status": right_status,
        "board_flags": board_flags,
        "flags": flags,
    }


def loop_timing(
    t_s: float,
    period_s: float,
    compute_s: float,
    round_trip_s: float,
    deadline_miss: bool,
    cycle: int,
    skipped_slots: int,
    *,
    missed: bool = False,
) -> dict[str, Any]:
    """/loop/timing: one control cycle's timing on the loop's clock; ``missed`` (no valid reply
    this cycle) is written only when true, clean cycles omit it."""
    out: dict[str, Any] = {
        "t": t_s,
        "period_s": period_s,
        "compute_s": compute_s,
        "round_trip_s": round_trip_s,
        "deadline_miss": deadline_miss,
        "cycle": cycle,
        "skipped_slots": skipped_slots,
    }
    if missed:
        out["missed"] = True
    return out


def link(t_s: float, counters: Mapping[str, int | float]) -> dict[str, Any]:
    """/link: the link's cumulative counters (and round-trip times where the caller adds them)."""
    return {"t": t_s, **counters}


EVENT_KINDS = tuple(_EVENTS["properties"]["event"]["enum"])


def event(t_s: float, kind: str, **fields: int | float | str | bool) -> dict[str, Any]:
    """/events: ``kind`` (one of ``EVENT_KINDS``) at run time ``t_s`` with flat ``fields``
    (``target=``, ``reason=``, ...; the schema's properties)."""
    if kind not in EVENT_KINDS:
        raise ValueError(f"unknown event {kind!r}; events are {', '.join(EVENT_KINDS)}")
    return {"t": t_s, "event": kind, **fields}


# -- encoding to and from the file ------------------------------------------------------------

_KEY = re.compile(r" ([A-Za-z_][A-Za-z0-9_]*)=")
_JSON_DECODER = json.JSONDecoder()


def event_text(message: Mapping[str, Any]) -> str:
    """An event as the Log text ``EVENT t=T key=VALUE ...`` (each value in JSON)."""
    fields = "".join(
        f" {key}={json.dumps(value)}" for key, value in message.items() if key != "event"
    )
    return f"{message['event']}{fields}"


def parse_event_text(text: str) -> dict[str, Any]:
    """The event dict of ``event_text``'s output; ``ValueError`` if it is not of that form."""
    kind, _, rest = text.partition(" ")
    out: dict[str, Any] = {"event": kind}
    pos = 0
    rest = " " + rest if rest else ""
    while pos < len(rest):
        match = _KEY.match(rest, pos)
        if match is None:
            raise ValueError(f"event text {text!r}: expected ' key=VALUE' at {pos}")
        value, pos = _JSON_DECODER.raw_decode(rest, match.end())
        out[match.group(1)] = value
    return out


def event_level(message: Mapping[str, Any]) -> str:
    """How bad an event is: 'ERROR' (fault), 'WARNING' (a stop or end for another reason than
    the path's completion, records dropped) or 'INFO'."""
    kind = message.get("event")
    if kind == "fault":
        return "ERROR"
    if kind in ("stopping", "end") and message.get("reason") not in (None, "path_complete"):
        return "WARNING"
    if kind == "log_closed" and message.get("dropped"):
        return "WARNING"
    return "INFO"


_COMPACT_JSON = json.JSONEncoder(separators=(",", ":"))
"""What ``json.dumps(message, separators=(",", ":"))`` uses, made once: dumps builds an encoder
per call with these arguments (about 1 us of a 3-6 us record, bench/loop.py)."""
_LEVELS = {name: Log.Level.Value(name) for name in ("INFO", "WARNING", "ERROR")}


def _fill_pose(out: Any, pose: Mapping[str, Any]) -> None:
    p, q = pose["position"], pose["orientation"]
    position, orientation = out.position, out.orientation
    position.x, position.y, position.z = p["x"], p["y"], p["z"]
    orientation.x, orientation.y = q["x"], q["y"]
    orientation.z, orientation.w = q["z"], q["w"]


def _fill_stamp(out: Any, stamp: Mapping[str, int]) -> None:
    out.seconds, out.nanos = stamp["sec"], stamp["nsec"]


def _encode_pose(log_time_ns: int, message: Mapping[str, Any]) -> bytes:
    pose = PoseInFrame(frame_id=message["frame_id"])
    _fill_stamp(pose.timestamp, message["timestamp"])
    _fill_pose(pose.pose, message["pose"])
    return pose.SerializeToString()


def _encode_event(log_time_ns: int, message: Mapping[str, Any]) -> bytes:
    log = Log(level=_LEVELS[event_level(message)], message=event_text(message), name=LOG_NAME)
    log.timestamp.FromNanoseconds(log_time_ns)
    return log.SerializeToString()


def _encode_path(log_time_ns: int, message: Mapping[str, Any]) -> bytes:
    poses = PosesInFrame(frame_id=message["frame_id"])
    _fill_stamp(poses.timestamp, message["timestamp"])
    for item in message["poses"]:
        _fill_pose(poses.poses.add(), item)
    return poses.SerializeToString()


def _encode_json(log_time_ns: int, message: Mapping[str, Any]) -> bytes:
    return _COMPACT_JSON.encode(message).encode()


_ENCODERS: dict[str, Callable[[int, Mapping[str, Any]], bytes]] = {
    TRUTH: _encode_pose,
    ODOM: _encode_pose,
    EVENTS: _encode_event,
    PATH: _encode_path,
}


def encoder(topic: str) -> Callable[[int, Mapping[str, Any]], bytes]:
    """``encode`` for one topic: ``(log_time_ns, message) -> bytes`` (the writer looks it up once
    per channel)."""
    return _ENCODERS.get(topic, _encode_json)


def encode(topic: str, log_time_ns: int, message: Mapping[str, Any]) -> bytes:
    """The bytes of ``message`` on ``topic`` (protobuf or compact JSON); ``TypeError`` /
    ``ValueError`` / ``KeyError`` when it is not of the topic's shape."""
    return _ENCODERS.get(topic, _encode_json)(log_time_ns, message)


def _pose_dict(pose: Pose) -> dict[str, Any]:
    p, q = pose.position, pose.orientation
    return {
        "position": {"x": p.x, "y": p.y, "z": p.z},
        "orientation": {"x": q.x, "y": q.y, "z": q.z, "w": q.w},
    }


def _decode_pose(data: bytes) -> dict[str, Any]:
    msg = PoseInFrame.FromString(data)
    stamp = {"sec": msg.timestamp.seconds, "nsec": msg.timestamp.nanos}
    return {"timestamp": stamp, "frame_id": msg.frame_id, "pose": _pose_dict(msg.pose)}


def _decode_poses(data: bytes) -> dict[str, Any]:
    msg = PosesInFrame.FromString(data)
    stamp = {"sec": msg.timestamp.seconds, "nsec": msg.timestamp.nanos}
    poses = [_pose_dict(p) for p in msg.poses]
    return {"timestamp": stamp, "frame_id": msg.frame_id, "poses": poses}


def _decode_log(data: bytes) -> dict[str, Any]:
    return parse_event_text(Log.FromString(data).message)


def _decode_json(data: bytes) -> Any:
    return _JSON_DECODER.decode(data.decode())


_DECODERS: dict[tuple[str, str], Callable[[bytes], Any]] = {
    (JSON, ""): _decode_json,
    (PROTOBUF, POSE_IN_FRAME): _decode_pose,
    (PROTOBUF, POSES_IN_FRAME): _decode_poses,
    (PROTOBUF, FOXGLOVE_LOG): _decode_log,
}


def decoder(encoding: str, schema: str) -> Callable[[bytes], Any] | None:
    """The decoder of a channel's messages (bytes -> the message dict), or None if unknown.

    Raises what the decoding meets on damaged bytes (``ValueError``, protobuf's ``DecodeError``,
    a subclass of ``Exception``)."""
    if encoding == JSON:
        return _decode_json
    return _DECODERS.get((encoding, schema))


def pose_from_message(message: Mapping[str, Any]) -> tuple[float, float, float]:
    """(x, y, theta) of a ``foxglove.PoseInFrame`` message; theta in (-pi, pi]."""
    pose = message["pose"]
    q = pose["orientation"]
    theta = 2.0 * math.atan2(q["z"], q["w"])
    if theta > math.pi:
        theta -= 2.0 * math.pi
    elif theta <= -math.pi:
        theta += 2.0 * math.pi
    return float(pose["position"]["x"]), float(pose["position"]["y"]), theta


def stamp_seconds(message: Mapping[str, Any]) -> float:
    """The ``timestamp`` of a PoseInFrame message in seconds."""
    ts = message["timestamp"]
    return ts["sec"] + ts["nsec"] * 1e-9


@dataclass(frozen=True)
class ChannelInfo:
    """A channel as registered in the MCAP file: what a viewer needs to decode its messages
    (the writer registers it and hands it to its tee, e.g. ``amr_hil.live``)."""

    topic: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str

    @classmethod
    def of(cls, topic: str) -> ChannelInfo:
        """The channel of one of amr-hil's topics."""
        return cls(topic, schema_name(topic), schema_encoding(topic), schema_bytes(topic),
                   message_encoding(topic))  # fmt: skip
