"""Shared test doubles (import as ``from helpers import FakeFirmware, ...``; tests/ is on
sys.path). The fake board has one class per side of the link: ``FakeFirmware`` (board side)
and ``FakeBoardPort`` (host side), see helpers/fake_board.py."""

from helpers.fake_board import (
    PATIENT_S,
    TIMEOUT_S,
    CanResponder,
    FakeBoardPort,
    FakeFirmware,
    PtyResponder,
)
from helpers.schemas import problems

__all__ = [
    "PATIENT_S",
    "TIMEOUT_S",
    "CanResponder",
    "FakeBoardPort",
    "FakeFirmware",
    "PtyResponder",
    "problems",
]
