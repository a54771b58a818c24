"""Bytes per control cycle and the maximum cycle rate of the CYCLE command (docs/protocol.md, 11).

Every figure is computed from frames the codec really encodes (a CYCLE request with 0.5 m/s on
both wheels and a full CYCLE reply), not from constants. Serial: 8N1, 10 bits per byte; one
exchange is the request then the reply (stop-and-wait), so the cycle time is both directions'
bits over the baud rate. CAN: classic base frames (11-bit ID); bits per frame = 47 + 8 n (SOF,
arbitration, control, data, CRC, delimiters, ACK, EOF, 3-bit interframe space), plus at most
floor((34 + 8 n - 1) / 4) stuff bits over the 34 + 8 n stuffed bits (SOF through CRC).
Processing time in the board and latency in adapters (USB latency timers) are not included.

Run: ``.venv/bin/python bench/protocol.py``
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from amr_hil.config import Config
from amr_hil.settings import wheel_map, wheel_units
from amr_hil_drivers.can_mapping import can_frames
from amr_hil_drivers.framing import encode_frame
from amr_hil_drivers.messages import CycleRequest, EncodersReply, reply_frame, request_frame

SERIAL_BITS_PER_BYTE = 10  # 8N1: start + 8 data + stop
BAUD_RATES = (115_200, 1_000_000)
CAN_BITRATE = 1_000_000


def can_frame_bits(data_bytes: int, *, worst_case_stuffing: bool) -> int:
    """Bits on the wire of one classic CAN base data frame, interframe space included."""
    bits = 47 + 8 * data_bytes
    if worst_case_stuffing:
        bits += (34 + 8 * data_bytes - 1) // 4
    return bits


def main() -> int:
    config = Config()
    units = wheel_units(config)
    words = wheel_map(config).to_axes(units.velocity_word(0.5), units.velocity_word(0.5))
    request = request_frame(CycleRequest(*words), seq=1)
    reply = reply_frame(
        request, EncodersReply(0xFFFFFFFF, -(1 << 31), (1 << 31) - 1, 0xFF, 0xFF, 0xFF)
    )
    req_wire, rep_wire = encode_frame(request), encode_frame(reply)

    print("CYCLE command, one control cycle = one request + one reply (stop-and-wait)")
    print()
    print("Serial (8N1, 10 bits per byte)")
    print(f"  host -> board: {len(req_wire)} bytes ({len(request.payload)} payload + 7 framing)")
    print(f"  board -> host: {len(rep_wire)} bytes ({len(reply.payload)} payload + 7 framing)")
    serial_bits = (len(req_wire) + len(rep_wire)) * SERIAL_BITS_PER_BYTE
    print(f"  per cycle: {len(req_wire) + len(rep_wire)} bytes = {serial_bits} bits")
    for baud in BAUD_RATES:
        cycle_s = serial_bits / baud
        print(
            f"  at {baud:>9,} baud: {cycle_s * 1e6:8.1f} us per cycle -> max "
            f"{1 / cycle_s:7.1f} Hz"
        )
    print()
    req_can, rep_can = can_frames(request), can_frames(reply)
    print(f"CAN (classic base frames, 11-bit IDs, {CAN_BITRATE:,} bit/s)")
    for label, pieces in (("host -> board", req_can), ("board -> host", rep_can)):
        sizes = [len(p.data) for p in pieces]
        worst = sum(can_frame_bits(n, worst_case_stuffing=True) for n in sizes)
        best = sum(can_frame_bits(n, worst_case_stuffing=False) for n in sizes)
        print(
            f"  {label}: {len(pieces)} frames (ID 0x{pieces[0].arbitration_id:03X}), data bytes "
            f"{' + '.join(map(str, sizes))} = {sum(sizes)}; {best} bits without stuffing, "
            f"{worst} bits with worst-case stuffing"
        )
    sizes = [len(p.data) for p in req_can + rep_can]
    for stuffing in (False, True):
        bits = sum(can_frame_bits(n, worst_case_stuffing=stuffing) for n in sizes)
        cycle_s = bits / CAN_BITRATE
        label = "worst-case stuffing" if stuffing else "no stuffing"
        print(
            f"  per cycle ({label}): {bits} bits = {cycle_s * 1e6:.1f} us -> max "
            f"{1 / cycle_s:.1f} Hz"
        )
    print()
    print(f"Loop rate configured: {config.loop.rate_hz:g} Hz")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
