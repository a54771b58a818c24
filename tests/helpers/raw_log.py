"""A run log read with mcap's own reader and mcap-protobuf-support's decoder, not amr_hil.log."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mcap.decoder import DecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory

from amr_hil.log import topics


class JsonDecoderFactory(DecoderFactory):
    def decoder_for(self, message_encoding: str, schema: Any) -> Any:
        return json.loads if message_encoding == "json" else None


def _pose(pose: Any) -> dict[str, Any]:
    p, q = pose.position, pose.orientation
    return {
        "position": {"x": p.x, "y": p.y, "z": p.z},
        "orientation": {"x": q.x, "y": q.y, "z": q.z, "w": q.w},
    }


def as_dict(decoded: Any) -> dict[str, Any]:
    """A decoded message as the dict amr-hil builds; Foxglove protobuf ones field by field."""
    if isinstance(decoded, dict):
        return decoded
    name = decoded.DESCRIPTOR.full_name
    if name == "foxglove.Log":
        return topics.parse_event_text(decoded.message)
    stamp_ns = decoded.timestamp.ToNanoseconds()
    out = {"timestamp": {"sec": stamp_ns // 10**9, "nsec": stamp_ns % 10**9},
           "frame_id": decoded.frame_id}  # fmt: skip
    if name == "foxglove.PosesInFrame":
        return out | {"poses": [_pose(p) for p in decoded.poses]}
    assert name == "foxglove.PoseInFrame", name
    return out | {"pose": _pose(decoded.pose)}


def metadata(file: Path) -> dict[str, dict[str, str]]:
    with file.open("rb") as fh:
        return {m.name: dict(m.metadata) for m in make_reader(fh).iter_metadata()}


def raw_messages(file: Path, *, log_time_order: bool = False) -> dict[str, list[tuple[int, Any]]]:
    """Every message by topic as (run time [ns], dict): the log time less the ``clock``
    metadata's ``start_unix_ns``."""
    origin = int(metadata(file).get("clock", {}).get("start_unix_ns", "0"))
    out: dict[str, list[tuple[int, Any]]] = {}
    with file.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[ProtobufDecoderFactory(),
                                                    JsonDecoderFactory()])  # fmt: skip
        for schema, channel, message, decoded in reader.iter_decoded_messages(
            log_time_order=log_time_order
        ):
            assert schema is not None
            assert schema.encoding == ("jsonschema" if channel.message_encoding == "json"
                                       else channel.message_encoding)  # fmt: skip
            out.setdefault(channel.topic, []).append((message.log_time - origin, as_dict(decoded)))
    return out
