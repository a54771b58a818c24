"""docs/protocol_vectors.json checked against the codec both ways, and against docs/protocol.md.

Each serial vector: its hex decodes to exactly its frame (CRC checked with an independent bitwise
CRC), the typed message decodes from the frame and encodes back to the same bytes. Each CAN
vector: the frame segments into exactly its CAN frames and reassembles. Each stream: the decoder
yields the stated frames and counters. Each timed stream: the decoder, fed the chunks at their
times and expired at the stated times, yields its frames then. Each board stream: the emulated
board's firmware (the Python one and the C core), fed the chunks at their times and looking
every 1 ms, sends exactly the stated replies within the stated times. Every hex string also
appears in docs/protocol.md.
"""

from __future__ import annotations

import json
from typing import Any

import pytest
from helpers.firmwares import FIRMWARES, with_firmware
from helpers.paths import PROTOCOL_VECTORS, ROOT

from amr_hil.config import Config
from amr_hil.settings import emulator_settings
from amr_hil_drivers import messages
from amr_hil_drivers.can_mapping import CanReassembler, can_frames
from amr_hil_drivers.codes import PROTOCOL_VERSION, REPLY_BIT
from amr_hil_drivers.framing import OVERHEAD, SYNC, Frame, FrameDecoder, crc16, encode_frame
from amr_hil_drivers.messages import decode_reply, decode_request, encode_reply, request_frame
from amr_hil_firmware_sim.firmwares import make_firmware
from amr_hil_firmware_sim.world import EmulatedWorld

DATA = json.loads(PROTOCOL_VECTORS.read_text())
SERIAL = [v for v in DATA["vectors"] if v["medium"] == "serial"]
CAN = [v for v in DATA["vectors"] if v["medium"] == "can"]


def crc_bitwise(data: bytes) -> int:
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def _frame(spec: dict[str, Any]) -> Frame:
    return Frame(spec["seq"], spec["addr"], spec["op"], bytes.fromhex(spec["payload"]))


def _message(spec: dict[str, Any]) -> Any:
    cls = getattr(messages, spec["type"])
    kwargs = {
        k: bytes.fromhex(v) if isinstance(v, str) else v for k, v in spec["fields"].items()
    }
    return cls(**kwargs)


def test_there_are_enough_vectors() -> None:
    assert len(DATA["vectors"]) >= 12
    assert DATA["protocol_version"] == PROTOCOL_VERSION
    kinds = {v["message"]["type"] for v in SERIAL}
    for name in ("PingRequest", "CycleRequest", "EncodersReply", "ChipRequest", "ErrorReply"):
        assert name in kinds


def test_crc_parameters_and_check_value() -> None:
    crc = DATA["crc"]
    assert (crc["poly"], crc["init"], crc["xorout"]) == ("0x1021", "0xFFFF", "0x0000")
    assert int(crc["check"], 16) == crc16(crc["check_input"].encode()) == 0x29B1


@pytest.mark.parametrize("vector", SERIAL, ids=[v["name"] for v in SERIAL])
def test_serial_vector(vector: dict[str, Any]) -> None:
    wire = bytes.fromhex(vector["hex"])
    assert wire[0] == SYNC and wire[1] == len(wire) - OVERHEAD
    assert int.from_bytes(wire[-2:], "big") == crc_bitwise(wire[1:-2])
    decoder = FrameDecoder()
    (frame,) = decoder.feed(wire)
    assert frame == _frame(vector["frame"])
    assert encode_frame(frame) == wire
    message = _message(vector["message"])
    if vector["message"]["kind"] == "request":
        assert decode_request(frame) == message
        assert request_frame(message, frame.seq) == frame
    else:
        assert decode_reply(frame) == message
        request = Frame(frame.seq, frame.addr & ~REPLY_BIT, frame.op)
        assert encode_reply(request, message) == wire


@pytest.mark.parametrize("vector", CAN, ids=[v["name"] for v in CAN])
def test_can_vector(vector: dict[str, Any]) -> None:
    frame = _frame(vector["frame"])
    expected = [(int(c["id"], 16), bytes.fromhex(c["data"])) for c in vector["can"]]
    assert [(c.arbitration_id, c.data) for c in can_frames(frame)] == expected
    reassembler = CanReassembler()
    out = [reassembler.feed(i, d, 0.0) for i, d in expected]
    assert out[-1] == frame and all(o is None for o in out[:-1])


@pytest.mark.parametrize("stream", DATA["streams"], ids=[s["name"] for s in DATA["streams"]])
def test_stream_vector(stream: dict[str, Any]) -> None:
    decoder = FrameDecoder()
    frames = decoder.feed(bytes.fromhex(stream["hex"]))
    stats = decoder.stats
    assert len(frames) == stream["frames"]
    assert (stats.crc_errors, stats.garbage_bytes, stats.oversized) == (
        stream["crc_errors"],
        stream["garbage_bytes"],
        stream["oversized"],
    )


@pytest.mark.parametrize(
    "stream", DATA["timed_streams"], ids=[s["name"] for s in DATA["timed_streams"]]
)
def test_timed_stream_vector(stream: dict[str, Any]) -> None:
    decoder = FrameDecoder()
    events = [(c["t_ms"], "feed", bytes.fromhex(c["hex"])) for c in stream["chunks"]]
    events += [(t, "expire", b"") for t in stream["expire_ms"]]
    frames_at = []
    for t_ms, kind, data in sorted(events, key=lambda e: e[0]):
        now_s = t_ms / 1000.0
        out = decoder.feed(data, now_s) if kind == "feed" else decoder.expire(now_s)
        frames_at += [t_ms] * len(out)
    assert frames_at == stream["frames_at_ms"]
    assert decoder.stats.timeouts == stream["timeouts"]
    assert decoder.stats.garbage_bytes == stream["garbage_bytes"]


@pytest.mark.parametrize("firmware_name", FIRMWARES)
@pytest.mark.parametrize(
    "stream", DATA["board_streams"], ids=[s["name"] for s in DATA["board_streams"]]
)
def test_board_stream_vector(stream: dict[str, Any], firmware_name: str) -> None:
    world = EmulatedWorld(emulator_settings(with_firmware(Config(), firmware_name)))
    firmware = make_firmware(world, world.settings)
    host = FrameDecoder()
    sent: list[tuple[int, bytes]] = []
    for t_ms in range(stream["until_ms"] + 1):
        now_s = t_ms / 1000.0
        out = b"".join(
            firmware.receive(bytes.fromhex(c["hex"]), now_s)
            for c in stream["chunks"]
            if c["t_ms"] == t_ms
        )
        out += firmware.tick(now_s)
        sent += [(t_ms, encode_frame(f)) for f in host.feed(out)]
    assert host.pending == 0 and host.stats.garbage_bytes == 0
    assert [wire.hex(" ") for _, wire in sent] == [r["hex"] for r in stream["replies"]]
    for (t_ms, _), reply in zip(sent, stream["replies"], strict=True):
        assert reply["from_ms"] <= t_ms <= reply["to_ms"], (t_ms, reply)


def test_document_lists_every_vector() -> None:
    text = (ROOT / "docs" / "protocol.md").read_text()
    for vector in SERIAL + DATA["streams"]:
        assert vector["hex"] in text, vector["name"]
    for stream in DATA["timed_streams"] + DATA["board_streams"]:
        assert stream["name"] in text, stream["name"]
        for reply in stream.get("replies", ()):
            assert reply["hex"] in text, stream["name"]
    for vector in CAN:
        for piece in vector["can"]:
            assert f"{piece['id']}: {piece['data']}" in text, vector["name"]
