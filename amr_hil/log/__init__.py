"""MCAP run log: topics (schemas, encodings, message builders), the threaded writer, the reader."""

from amr_hil.log.errors import LogError
from amr_hil.log.reader import LogMessage, ReadReport, RunLog
from amr_hil.log.topics import SCHEMA_VERSION, SCHEMAS, TOPICS, pose_from_message, pose_in_frame
from amr_hil.log.writer import RunLogWriter

__all__ = [
    "SCHEMAS",
    "SCHEMA_VERSION",
    "TOPICS",
    "LogError",
    "LogMessage",
    "ReadReport",
    "RunLog",
    "RunLogWriter",
    "pose_from_message",
    "pose_in_frame",
]
