"""Shared test doubles (import as ``from helpers import FakeBoard, ...``; tests/ is on sys.path)."""

from helpers.fake_board import PATIENT_S, TIMEOUT_S, CanResponder, FakeBoard, PtyResponder
from helpers.schemas import problems

__all__ = ["PATIENT_S", "TIMEOUT_S", "CanResponder", "FakeBoard", "PtyResponder", "problems"]
