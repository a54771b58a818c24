"""Run docs/protocol_vectors.json against a board on a serial port (bring-up, docs/firmware.md).

Step 1, the microcontroller alone: every vector whose reply does not depend on the LM629s is
sent as documented, and the reply is compared with the documented one as a real board gives
it (no simulator flag; SIM_TRUTH answered 0x03, unknown command). With ``--chips`` (step 2,
chips fitted, motors unplugged) the chip vectors follow: RDSTAT after a reset, LTRJ, LFIL, STT;
the board is reset again at the end. One line per vector; exit status 0 when all match, 1 when
one does not, 2 when the port cannot be opened.

Run: ``.venv/bin/python firmware/ports/avr/vectors.py /dev/ttyACM0 [--baud 115200] [--chips]``
(any pyserial URL; ``simavr://NAME`` is the firmware in simavr, see
amr_hil_firmware_sim.simavr_board).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import serial

from amr_hil_drivers import messages
from amr_hil_drivers.codes import BoardFlag, PingFlag, Result
from amr_hil_drivers.framing import Frame, FrameDecoder, encode_frame
from amr_hil_drivers.messages import (
    BoardStatusReply,
    ChipReply,
    ClearFlagsReply,
    EncodersReply,
    ErrorReply,
    PingReply,
    PingRequest,
    SimTruthReply,
    decode_reply,
    encode_request,
)

VECTORS = Path(__file__).resolve().parents[3] / "docs" / "protocol_vectors.json"
REPLY_TIMEOUT_S = 0.2


def load(path: Path = VECTORS) -> tuple[dict[str, dict[str, Any]], dict[str, dict[str, Any]]]:
    data = json.loads(path.read_text(encoding="utf-8"))
    serial_vectors = {v["name"]: v for v in data["vectors"] if v["medium"] == "serial"}
    return serial_vectors, {s["name"]: s for s in data["streams"]}


def documented(vector: dict[str, Any]) -> Any:
    """The typed message of a vector, as a real board sends it."""
    spec = vector["message"]
    fields = {k: bytes.fromhex(v) if isinstance(v, str) else v for k, v in spec["fields"].items()}
    message = getattr(messages, spec["type"])(**fields)
    if isinstance(message, PingReply):
        return dataclasses.replace(message, flags=message.flags & ~PingFlag.SIMULATOR)
    if isinstance(message, EncodersReply | BoardStatusReply | ClearFlagsReply):
        return dataclasses.replace(message, flags=message.flags & ~BoardFlag.SIMULATOR)
    if isinstance(message, SimTruthReply):
        return ErrorReply(Result.UNKNOWN)
    return message


class Port:
    """Frames out, reply frames in, on a pyserial port."""

    def __init__(self, port: serial.SerialBase) -> None:
        self.port = port
        self.decoder = FrameDecoder()

    def replies(self, data: bytes, count: int) -> list[Frame]:
        """Send ``data``; the next ``count`` frames (fewer if none comes in time)."""
        self.port.write(data)
        frames: list[Frame] = []
        while len(frames) < count:
            chunk = self.port.read(max(1, self.port.in_waiting))
            if not chunk:
                break
            frames += self.decoder.feed(chunk)
        return frames


@dataclasses.dataclass(frozen=True)
class Check:
    name: str
    request: bytes
    expected: list[Any]
    compare: Callable[[Any, Any], bool] = lambda got, want: got == want
    shown: str | None = None
    """What is compared, when not the whole of ``expected``."""


def _status_like(got: Any, want: Any) -> bool:
    """BOARD_STATUS: the counters are this board's; flags and the watchdog period as set."""
    return isinstance(got, BoardStatusReply) and (got.flags, got.watchdog_ms) == (
        want.flags,
        want.watchdog_ms,
    )


def checks(vectors: dict[str, Any], streams: dict[str, Any], chips: bool) -> list[Check]:
    def hexed(name: str) -> bytes:
        return bytes.fromhex(vectors[name]["hex"])

    def reply(name: str) -> Any:
        return documented(vectors[name])

    bad_crc = bytearray(encode_request(PingRequest(), 15))
    bad_crc[-2] ^= 0x10
    ping = reply("ping-reply")
    out = [
        Check("board-reset", hexed("board-reset-request"), [reply("board-reset-reply")]),
        Check("ping", hexed("ping-request"), [ping]),
        Check("set-watchdog", hexed("set-watchdog-request"), [reply("set-watchdog-reply")]),
        Check("clear-flags", hexed("clear-flags-request"), [reply("clear-flags-reply")]),
        Check("sim-truth", hexed("sim-truth-request"), [reply("sim-truth-reply")]),
        Check("unknown-command", encode_frame(Frame(16, 0, 0x42)),
              [reply("unknown-command-reply")]),
        Check("bad-crc", bytes(bad_crc), [reply("bad-crc-reply")]),
        Check("stream-bad-crc-then-ping", bytes.fromhex(streams["stream-bad-crc-then-ping"]["hex"]),
              [ErrorReply(Result.BAD_CRC), ping]),
        Check("board-status", hexed("board-status-request"),
              [dataclasses.replace(reply("board-status-reply"), flags=0)], _status_like,
              "flags 0x00 and watchdog 200 ms (the counters are this board's)"),
    ]  # fmt: skip
    if chips:
        out += [
            Check("board-reset", hexed("board-reset-request"), [reply("board-reset-reply")]),
            Check("rdstat", hexed("rdstat-request"), [reply("rdstat-reply")]),
            Check("ltrj", hexed("ltrj-request"), [reply("ltrj-reply")]),
            Check("lfil", hexed("lfil-request"), [ChipReply(b"")]),
            Check("stt", hexed("stt-request"), [ChipReply(b"")]),
            Check("board-reset", hexed("board-reset-request"), [reply("board-reset-reply")]),
        ]
    return out


def run(port: Port, items: list[Check], out: Callable[[str], None] = print) -> int:
    failed = 0
    for item in items:
        frames = port.replies(item.request, len(item.expected))
        got = [decode_reply(f) for f in frames]
        ok = len(got) == len(item.expected) and all(
            item.compare(g, w) for g, w in zip(got, item.expected, strict=True)
        )
        failed += not ok
        shown = "; ".join(str(g) for g in got) or "no reply"
        out(f"{'ok  ' if ok else 'FAIL'} {item.name}: {shown}")
        if not ok:
            out(f"     expected: {item.shown or '; '.join(str(w) for w in item.expected)}")
    out(f"{len(items) - failed} of {len(items)} vectors match")
    return 1 if failed else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("port", help="serial port or pyserial URL, e.g. /dev/ttyACM0")
    parser.add_argument("--baud", type=int, default=1_000_000, help="1000000 (default) or 115200")
    parser.add_argument("--chips", action="store_true", help="also the LM629 vectors (step 2)")
    args = parser.parse_args(argv)
    vectors, streams = load()
    try:
        handle = serial.serial_for_url(args.port, baudrate=args.baud, timeout=REPLY_TIMEOUT_S)
    except (serial.SerialException, OSError, ValueError) as err:
        print(f"vectors.py: cannot open {args.port}: {err}")
        return 2
    with handle:
        handle.reset_input_buffer()
        return run(Port(handle), checks(vectors, streams, args.chips))


if __name__ == "__main__":
    sys.exit(main())
