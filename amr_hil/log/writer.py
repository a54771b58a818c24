"""``RunLogWriter``: the MCAP run log, written by a thread so the control loop never waits on disk.

Lifecycle: the constructor opens the file, writes the header and the metadata records
``config``, ``path`` and ``versions`` and flushes them to the OS; ``write()`` only appends to a
deque (no lock, no wake-up of the writer thread); the writer thread wakes every
``DRAIN_PERIOD_S``, encodes the JSON of what is pending, adds the messages to the open chunk
(zstd) and closes the chunk (``mcap.writer.Writer.flush()``) at least every ``flush_period_s``,
so a killed process loses at most that much. Waking on a period rather than on every record
keeps the writer from competing with the control loop for the GIL several times per cycle (about
7 records per cycle at 100 Hz): it takes the GIL ~50 times a second, for a batch at a time.
A full queue (``queue_size`` records pending) drops the record and counts it (``dropped``); the
count is written at close in a final ``/events`` message and the ``log_stats`` metadata.
``close()`` is idempotent and runs on every exit path of the context manager.

``tee`` (optional, e.g. ``amr_hil.live``) is told every channel when the writer registers it
and every message as the bytes that go into the file, from the thread that writes the file:
a live viewer is served exactly what the log holds, whatever its encodings.

``threaded=False`` writes synchronously and flushes on the log clock instead of wall time: the
file's bytes are then a function of the messages alone (deterministic tests, lockstep runs).

Log times are Unix ns: the caller stamps its records with the run's wall-clock start plus its
run clock and tells the writer that start once, before the first record
(``set_time_origin``); it goes into the ``clock`` metadata record, ahead of every message, so a
reader recovers the run clock of records that carry no ``t`` (the Foxglove poses).
"""

from __future__ import annotations

import contextlib
import json
import math
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO, Any, Protocol

from mcap.writer import CompressionType, Writer

from amr_hil import __version__
from amr_hil.log import topics
from amr_hil.log.errors import LogError
from amr_hil.log.topics import ChannelInfo

try:
    import zstandard  # noqa: F401

    COMPRESSION = CompressionType.ZSTD
except ImportError:  # pragma: no cover - depends on the installed extras
    COMPRESSION = CompressionType.LZ4

PROFILE = ""
LIBRARY = f"amr-hil/{__version__}"
DRAIN_PERIOD_S = 0.02
"""The writer thread's wake-up period [s]; the pending records are written in one batch."""


class _ToDict(Protocol):
    def to_dict(self) -> Mapping[str, Any]: ...


def _json(value: Any) -> str:
    return json.dumps(value, sort_keys=True)


def config_metadata(config: _ToDict) -> dict[str, str]:
    """The ``config`` metadata record: one JSON string per config section, plus ``json``."""
    data = dict(config.to_dict())
    out = {name: _json(table) for name, table in data.items()}
    out["json"] = _json(data)
    return out


def path_metadata(path: _ToDict) -> dict[str, str]:
    """The ``path`` metadata record: the whole path as ``json``, and its source file."""
    data = dict(path.to_dict())
    return {"json": _json(data), "source": str(data.get("source", ""))}


class _Channel:
    """A registered channel: its id, its topic's encoder and the next sequence number."""

    __slots__ = ("channel_id", "encode", "sequence")

    def __init__(self, channel_id: int, encode: Callable[[int, Mapping[str, Any]], bytes]) -> None:
        self.channel_id = channel_id
        self.encode = encode
        self.sequence = 0


class LogTee(Protocol):
    """Receives a copy of what the writer writes; must not block (it runs on the writer's
    thread, or on the loop's when unthreaded)."""

    def channel(self, info: ChannelInfo) -> None: ...
    def message(self, topic: str, log_time_ns: int, data: bytes) -> None: ...


def _check_parents(file: Path) -> None:
    """A parent of ``file`` that exists must be a folder: mkdir's "File exists" for
    ``/etc/hostname/x.mcap`` hides the cause ("not a directory")."""
    for parent in file.parents:
        if parent.exists() or parent.is_symlink():
            if not parent.is_dir():
                raise LogError(f"log {file}: cannot be created ({parent} is not a directory)")
            return


class RunLogWriter:
    """MCAP run log writer (context manager); ``write()`` never blocks the caller.

    Raises ``LogError`` when the file cannot be created or written (a full disk: at once when
    unthreaded, else from the next ``write()`` or from ``close()``), on an unknown topic and on a
    ``write()`` after ``close()``; never a bare ``OSError``.
    """

    def __init__(
        self,
        file: Path | str,
        *,
        config: _ToDict,
        path: _ToDict,
        versions: Mapping[str, str],
        queue_size: int = 10_000,
        flush_period_s: float = 1.0,
        threaded: bool = True,
        chunk_size: int = 1024 * 1024,
        tee: LogTee | None = None,
    ) -> None:
        if queue_size <= 0:
            raise LogError(f"log {file}: queue_size must be positive, got {queue_size}")
        if not flush_period_s > 0.0:
            raise LogError(f"log {file}: flush_period_s must be positive, got {flush_period_s}")
        self.file = Path(file)
        self._flush_period_s = float(flush_period_s)
        period_ns = flush_period_s * 1e9  # inf past ~1.8e299 s, where int() would overflow
        self._flush_period_ns = int(period_ns) if math.isfinite(period_ns) else math.inf
        self._threaded = threaded
        self._tee = tee
        self._lock = threading.Lock()
        self._dropped = 0
        self._written = 0
        self._last_time_ns = 0
        self._closed = False
        self._origin_set = False
        self._origin_ns = 0
        self._error: BaseException | None = None
        self._channels: dict[str, _Channel] = {}
        _check_parents(self.file)
        existed = self.file.exists()
        try:
            self.file.parent.mkdir(parents=True, exist_ok=True)
            self._fh: IO[bytes] = self.file.open("wb")
        except OSError as err:
            raise LogError(f"log {self.file}: cannot be created ({err.strerror})") from None
        try:
            self._mcap = Writer(
                self._fh,
                chunk_size=chunk_size,
                compression=COMPRESSION,
                enable_data_crcs=True,  # the data section's CRC covers the metadata records too
            )
            self._mcap.start(profile=PROFILE, library=LIBRARY)
            self._mcap.add_metadata(topics.META_CONFIG, config_metadata(config))
            self._mcap.add_metadata(topics.META_PATH, path_metadata(path))
            all_versions = {"amr_hil": __version__, **{k: str(v) for k, v in versions.items()}}
            all_versions[topics.SCHEMA_VERSION_KEY] = topics.SCHEMA_VERSION
            self._mcap.add_metadata(topics.META_VERSIONS, all_versions)
            self._mcap.flush()
        except OSError as err:
            with contextlib.suppress(OSError):  # closing flushes the same full buffer again
                self._fh.close()
            left = self._remove_unwritten(existed)
            raise LogError(
                f"log {self.file}: cannot be written ({err.strerror or err}){left}"
            ) from None
        except BaseException:
            self._fh.close()
            raise
        self._last_flush_wall = time.monotonic()
        self._last_flush_log_ns = 0
        self._queue_size = queue_size
        self._pending: deque[tuple[str | None, int, Mapping[str, Any]]] = deque()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if threaded:
            self._thread = threading.Thread(target=self._drain, name="run-log-writer", daemon=True)
            self._thread.start()

    def _remove_unwritten(self, existed: bool) -> str:
        """After the header could not be written (a full disk): remove the file this writer
        created, so no empty log is left that looks like a run; says what was done."""
        if existed or not self.file.is_file():
            return ""  # a device (/dev/full) or a file that was there before: not ours to delete
        try:
            self.file.unlink()
        except OSError as err:
            return f"; the empty file could not be removed ({err.strerror})"
        return "; nothing was kept"

    @property
    def time_origin_ns(self) -> int:
        """The Unix time [ns] of run-clock 0 given to ``set_time_origin`` (0 until then)."""
        return self._origin_ns

    @property
    def dropped(self) -> int:
        """Records dropped because the queue was full."""
        return self._dropped

    @property
    def written(self) -> int:
        """Records written to the file so far."""
        return self._written

    def __enter__(self) -> RunLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def set_time_origin(self, start_unix_ns: int) -> None:
        """The Unix time [ns] of run-clock 0, once and before the first ``write()``: written as
        the ``clock`` metadata record (``start_unix_ns``), ahead of every message."""
        if self._closed:
            raise LogError(f"log {self.file}: time origin set after close")
        if self._origin_set or self._written or self._pending:
            raise LogError(f"log {self.file}: the time origin is set once, before any record")
        self._origin_set = True
        self._origin_ns = int(start_unix_ns)
        item = (None, self._origin_ns, {})
        if self._threaded:
            self._pending.append(item)
        else:
            self._write_one(item)

    def write(self, topic: str, log_time_ns: int, message: Mapping[str, Any]) -> None:
        """Queue one record; ``message`` belongs to the log from now on (do not mutate it)."""
        if self._closed:
            raise LogError(f"log {self.file}: write to {topic} after close")
        if self._error is not None:
            raise LogError(f"log {self.file}: writer failed ({self._error})")
        if topic not in topics.SCHEMAS:
            raise LogError(f"log {self.file}: unknown topic {topic!r}")
        item = (topic, int(log_time_ns), message)
        if not self._threaded:
            try:
                self._write_one(item)
                self._maybe_flush(time.monotonic())
            except OSError as err:
                self._error = err
                raise LogError(f"log {self.file}: cannot be written ({err.strerror or err})"
                               ) from None
            return
        if len(self._pending) >= self._queue_size:
            with self._lock:
                self._dropped += 1
            return
        self._pending.append(item)

    def _channel(self, topic: str) -> _Channel:
        channel = self._channels.get(topic)
        if channel is None:
            spec = ChannelInfo.of(topic)
            schema_id = self._mcap.register_schema(
                name=spec.schema_name, encoding=spec.schema_encoding, data=spec.schema_data
            )
            channel_id = self._mcap.register_channel(
                topic=topic,
                message_encoding=spec.message_encoding,
                schema_id=schema_id,
                metadata={topics.SCHEMA_VERSION_KEY: topics.SCHEMA_VERSION},
            )
            channel = self._channels[topic] = _Channel(channel_id, topics.encoder(topic))
            if self._tee is not None:
                self._tee.channel(spec)
        return channel

    def _write_one(self, item: tuple[str | None, int, Mapping[str, Any]]) -> None:
        topic, log_time_ns, message = item
        if topic is None:
            self._mcap.add_metadata(topics.META_CLOCK, {"start_unix_ns": str(log_time_ns)})
            return
        channel = self._channels.get(topic) or self._channel(topic)
        try:
            data = channel.encode(log_time_ns, message)
        except (TypeError, ValueError, KeyError, AttributeError) as err:
            raise LogError(f"{topic} message cannot be encoded: {err!r}") from None
        sequence = channel.sequence
        channel.sequence = sequence + 1
        self._mcap.add_message(channel.channel_id, log_time_ns, data, log_time_ns, sequence)
        self._written += 1
        if log_time_ns > self._last_time_ns:
            self._last_time_ns = log_time_ns
        if self._tee is not None:
            self._tee.message(topic, log_time_ns, data)

    def _maybe_flush(self, now: float) -> None:
        if self._threaded:
            due = now - self._last_flush_wall >= self._flush_period_s
        else:
            due = self._last_time_ns - self._last_flush_log_ns >= self._flush_period_ns
        if due:
            self._mcap.flush()
            self._last_flush_wall = now
            self._last_flush_log_ns = self._last_time_ns

    def _drain(self) -> None:
        pending = self._pending
        try:
            while True:
                stopping = self._stop.wait(DRAIN_PERIOD_S)
                while pending:
                    self._write_one(pending.popleft())
                self._maybe_flush(time.monotonic())
                if stopping:
                    return
        except BaseException as err:
            self._error = err
            pending.clear()

    def close(self) -> None:
        """Drain the queue, write the closing record and the summary, close the file."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._thread is not None:
                self._stop.set()
                self._thread.join()
            if self._error is None:
                written, dropped = self._written, self._dropped
                last_ns = max(self._last_time_ns, self._origin_ns)
                t_s = (last_ns - self._origin_ns) * 1e-9
                stats = topics.event(t_s, "log_closed", dropped=dropped, messages=written)
                self._write_one((topics.EVENTS, last_ns, stats))
                self._mcap.add_metadata(
                    topics.META_LOG_STATS, {"dropped": str(dropped), "messages": str(written)}
                )
                self._mcap.finish()
        except OSError as err:
            self._error = self._error or err
        finally:
            try:
                self._fh.close()
            except OSError as err:
                self._error = self._error or err
        if self._dropped:
            print(
                f"amr-hil: log {self.file}: {self._dropped} records dropped (writer queue full)",
                file=sys.stderr,
            )
        if self._error is not None:
            raise LogError(f"log {self.file}: writer failed ({self._error})")
