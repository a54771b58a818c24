"""Streaming, damage-tolerant reader of run logs, on mcap's ``StreamReader(validate_crcs=True)``.

mcap's reader parses the records, decompresses each chunk (one in memory at a time) and checks
the chunk and data-section CRCs; what it raises on damage (``EndOfFile``, ``CRCValidationError``,
a decompression error, ``InvalidMagic`` after the footer) ends the pass: everything before it is
yielded and ``RunLog.report`` says how much was recovered and why it stopped. On top of it,
``_DamageAwareReader`` looks at each record's opcode and length before mcap trusts them: a length
past the end of the file is damage, an opcode outside the spec's range (< 0x80) is damage, and a
record of a private opcode (>= 0x80; amr-hil writes none, so it is a corrupted opcode byte) or
one whose body does not have its opcode's shape (a chunk whose opcode byte reads footer, say) is
skipped and reported instead of being read as the end of the file. A file that is not MCAP and a
channel of an unknown schema version raise one ``LogError``.

Messages are decoded by their channel's encoding and schema (``topics.decoder``): JSON, and the
Foxglove protobuf messages of version 2; each comes with its log time (Unix ns in version 2)
and its run-clock time (log time minus the ``clock`` metadata's ``start_unix_ns``).
"""

from __future__ import annotations

import json
import os
import stat
import struct
import sys
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import EndOfFile, InvalidMagic, McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata
from mcap.records import Schema as SchemaRecord
from mcap.stream_reader import CRCValidationError, StreamReader

from amr_hil.log import topics
from amr_hil.log.errors import LogError

_KNOWN_OPCODES = {int(op) for op in Opcode}
_FIXED_BODY = {Opcode.FOOTER: 20, Opcode.SUMMARY_OFFSET: 17, Opcode.DATA_END: 4}
_MISFIT = 0x100
"""Added to the opcode of a record whose body does not have that record's shape."""
_PARSE_ERRORS = (McapError, ValueError, struct.error, UnicodeDecodeError, RuntimeError, EOFError)
"""What mcap's record parsing and chunk decompression raise on damaged bytes (zstandard's
``ZstdError`` and lz4's decompression errors are ``ValueError`` / ``RuntimeError`` subclasses)."""


def _message_index_fits(body: bytes) -> bool:
    if len(body) < 6:
        return False
    size = int.from_bytes(body[2:6], "little")
    return size % 16 == 0 and len(body) == 6 + size


class _Damage(Exception):
    """Internal: the file is damaged at this point; the message says how."""


class _DamageAwareReader(StreamReader):
    """mcap's ``StreamReader`` that checks each record's length and opcode before parsing it.

    ``skipped`` lists (opcode, offset) of the records skipped as damaged (``_MISFIT`` added to
    the opcode of a misfit); ``record_end`` is the offset just past the last record started.
    """

    def __init__(self, fh: IO[bytes], file_bytes: int, *, emit_chunks: bool = False) -> None:
        super().__init__(fh, emit_chunks=emit_chunks, validate_crcs=True, record_size_limit=None)
        self.file_bytes = file_bytes
        self.skipped: list[tuple[int, int]] = []
        self.record_end = 8

    @property
    def position(self) -> int:
        """Bytes consumed so far (the file offset: the reader starts at the magic)."""
        return int(self._stream.count)

    def _read_record(self, opcode: int, length: int) -> Any:
        offset = self.position - 9
        remaining = self.file_bytes - self.position
        if length > remaining:
            raise _Damage(
                f"record at byte {offset} needs {length} bytes, only {remaining} remain "
                "(truncated or corrupted)"
            )
        self.record_end = self.position + length
        if opcode not in _KNOWN_OPCODES:
            if opcode < 0x80:
                raise _Damage(f"unknown record opcode 0x{opcode:02x} at byte {offset} (corrupted)")
            self._stream.read(length)
            self.skipped.append((opcode, offset))
            return None
        if opcode in _FIXED_BODY and length != _FIXED_BODY[opcode]:
            self._stream.read(length)
            self.skipped.append((_MISFIT | opcode, offset))
            return None
        if opcode == Opcode.MESSAGE_INDEX:  # checked, not parsed: a pass in order needs none
            if not _message_index_fits(self._stream.read(length)):
                self.skipped.append((_MISFIT | opcode, offset))
            return None
        return super()._read_record(opcode, length)


def _damage_text(err: BaseException, reader: _DamageAwareReader) -> str:
    """One phrase for what mcap (or the checks above) met."""
    if isinstance(err, _Damage):
        return str(err)
    if isinstance(err, EndOfFile):
        if reader.position == reader.record_end:
            return f"file ends at byte {reader.position} without a footer (truncated)"
        return f"file ends inside the record at byte {reader.record_end} (truncated)"
    if isinstance(err, CRCValidationError):
        where = "data section" if isinstance(err.record, DataEnd) else "chunk"
        return f"{where} fails its CRC check (corrupted)"
    if isinstance(err, InvalidMagic):
        return "no MCAP magic after the footer (corrupted)"
    what = f"{type(err).__name__}: {err}" if str(err) else type(err).__name__
    return f"malformed record near byte {reader.record_end} ({what}; corrupted)"


@dataclass(frozen=True)
class LogMessage:
    """One decoded message: ``log_time_ns`` as in the file, ``run_time_ns`` on the run clock."""

    topic: str
    log_time_ns: int
    data: dict[str, Any]
    run_time_ns: int


@dataclass(frozen=True)
class ReadReport:
    """How a pass over a log went: what was recovered and where it stopped."""

    file: str
    messages: int
    first_time_ns: int | None
    last_time_ns: int | None
    complete: bool
    damage: str | None
    bytes_read: int
    file_bytes: int

    @property
    def seconds(self) -> float:
        """Span of the recovered messages' log times [s]."""
        if self.first_time_ns is None or self.last_time_ns is None:
            return 0.0
        return (self.last_time_ns - self.first_time_ns) * 1e-9

    @property
    def warning(self) -> str | None:
        """One line for the user when the file was damaged, else None."""
        if self.damage is None:
            return None
        return (
            f"log {self.file} is damaged: {self.damage}; recovered {self.messages} messages "
            f"({self.seconds:.2f} s, {self.bytes_read} of {self.file_bytes} bytes)"
        )


@dataclass(frozen=True)
class _Channel:
    topic: str
    decode: Callable[[bytes], Any]
    kind: str  # what a message is, for the damage text: "JSON" or "protobuf"


class RunLog:
    """A run log opened for streaming reads.

    Opening reads the header and the metadata records at the start of the file (``config``,
    ``path``, ``versions``, ``clock``); ``messages()`` makes one pass over the file, and can be
    called again. Raises ``LogError`` when the file is missing, not MCAP, or of an unknown
    schema version.
    """

    def __init__(
        self,
        file: Path | str,
        *,
        progress: bool | None = None,
        on_warning: Callable[[str], None] | None = None,
    ) -> None:
        self.file = Path(file)
        self.progress = sys.stderr.isatty() if progress is None else progress
        self.on_warning = on_warning
        self.metadata: dict[str, dict[str, str]] = {}
        self.header: Header | None = None
        self.report: ReadReport | None = None
        try:
            info = self.file.stat()
            if stat.S_ISDIR(info.st_mode):
                raise LogError(f"log {self.file}: is a directory, expected an MCAP file")
            if not stat.S_ISREG(info.st_mode):
                raise LogError(f"log {self.file}: not a regular file, expected an MCAP file")
            self.file_bytes = info.st_size
            with self.file.open("rb") as fh:
                self._open(fh)
        except FileNotFoundError:
            raise LogError(f"log {self.file}: no such file") from None
        except PermissionError:
            raise LogError(f"log {self.file}: permission denied") from None
        except OSError as err:
            raise LogError(f"log {self.file}: cannot be read ({err.strerror})") from None
        version = self.metadata.get(topics.META_VERSIONS, {}).get(topics.SCHEMA_VERSION_KEY)
        if version is not None and version not in topics.READABLE_VERSIONS:
            raise LogError(self._version_message(f"the log says schema version {version!r}"))
        self.time_origin_ns = self._time_origin()

    def _version_message(self, what: str) -> str:
        readable = " and ".join(topics.READABLE_VERSIONS)
        return f"log {self.file}: unknown schema version: {what}; this amr-hil reads {readable}"

    def _time_origin(self) -> int:
        """``clock.start_unix_ns``: the Unix time of run-clock 0; 0 (run clock) when absent."""
        raw = self.metadata.get(topics.META_CLOCK, {}).get("start_unix_ns", "0")
        try:
            return int(raw)
        except ValueError:
            raise LogError(f"log {self.file}: metadata 'clock' start_unix_ns {raw!r}") from None

    def _open(self, fh: IO[bytes]) -> None:
        if fh.read(8) != bytes((137, 77, 67, 65, 80, 48, 13, 10)):
            raise LogError(f"log {self.file}: not an MCAP file (no MCAP magic at its start)")
        fh.seek(0)
        reader = _DamageAwareReader(fh, self.file_bytes, emit_chunks=True)
        try:
            for record in reader.records:
                if isinstance(record, Header):
                    self.header = record
                elif isinstance(record, Metadata):
                    self.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Chunk | Message | DataEnd | Footer):
                    return
        except (_Damage, *_PARSE_ERRORS):
            return  # messages() meets the same damage and reports it

    def messages(self, topic_filter: Iterable[str] | None = None) -> Iterator[LogMessage]:
        """Yield the messages in file order; set ``report`` when the pass ends."""
        wanted = None if topic_filter is None else set(topic_filter)
        origin = self.time_origin_ns
        channels: dict[int, _Channel] = {}
        schemas: dict[int, str] = {}
        count = 0
        first: int | None = None
        last: int | None = None
        damage: str | None = None
        complete = False
        end = 8
        bar = self._progress_bar()
        try:
            with self.file.open("rb") as fh:
                reader = _DamageAwareReader(fh, self.file_bytes)
                try:
                    for record in reader.records:
                        if bar is not None:
                            bar.update(reader.position - bar.n)
                        if isinstance(record, Message):
                            channel = channels.get(record.channel_id)
                            if channel is None:
                                raise _Damage(
                                    f"message on unknown channel id {record.channel_id} (corrupted)"
                                )
                            data = self._decode(channel, record.data)
                            count += 1
                            first = record.log_time if first is None else first
                            last = record.log_time
                            if wanted is None or channel.topic in wanted:
                                yield LogMessage(
                                    channel.topic, record.log_time, data, record.log_time - origin
                                )
                        elif isinstance(record, Channel):
                            channels[record.id] = self._channel(record, schemas)
                        elif isinstance(record, SchemaRecord):
                            schemas[record.id] = record.name
                        elif isinstance(record, Metadata):
                            self.metadata[record.name] = dict(record.metadata)
                        elif isinstance(record, Footer):
                            complete = True
                        end = reader.position
                    end = reader.position  # past the closing magic
                except (_Damage, *_PARSE_ERRORS) as err:
                    damage = _damage_text(err, reader)
        except OSError as err:
            raise LogError(f"log {self.file}: cannot be read ({err.strerror})") from None
        finally:
            if bar is not None:
                bar.close()
        if reader.skipped:
            opcode, offset = reader.skipped[0]
            what = "does not fit its opcode" if opcode & _MISFIT else "has an unknown opcode"
            note = (
                f"skipped {len(reader.skipped)} damaged record(s) (the first, opcode "
                f"0x{opcode & 0xFF:02x} at byte {offset}, {what}; corrupted)"
            )
            damage = note if damage is None else f"{note}; {damage}"
        self.report = ReadReport(
            file=str(self.file),
            messages=count,
            first_time_ns=first,
            last_time_ns=last,
            complete=complete and damage is None,
            damage=damage,
            bytes_read=end,
            file_bytes=self.file_bytes,
        )
        if self.report.warning is not None and self.on_warning is not None:
            self.on_warning(self.report.warning)

    def _channel(self, record: Channel, schemas: dict[int, str]) -> _Channel:
        version = record.metadata.get(topics.SCHEMA_VERSION_KEY)
        if version not in topics.READABLE_VERSIONS:
            what = "no schema version" if version is None else f"schema version {version!r}"
            raise LogError(self._version_message(f"channel {record.topic} has {what}"))
        schema = schemas.get(record.schema_id, "")
        decode = topics.decoder(record.message_encoding, schema)
        if decode is None:
            raise LogError(
                f"log {self.file}: channel {record.topic} is {record.message_encoding} "
                f"{schema!r}, which this amr-hil does not read"
            )
        kind = "JSON" if record.message_encoding == topics.JSON else record.message_encoding
        return _Channel(record.topic, decode, kind)

    @staticmethod
    def _decode(channel: _Channel, data: bytes) -> dict[str, Any]:
        try:
            value = channel.decode(data)
        except Exception:  # json, UTF-8 and protobuf decode errors: the bytes are damaged
            raise _Damage(f"a {channel.topic} message is not valid {channel.kind} (corrupted)"
                          ) from None  # fmt: skip
        if not isinstance(value, dict):
            raise _Damage(f"a {channel.topic} message is not a JSON object (corrupted)")
        return value

    def _progress_bar(self) -> Any:
        if not self.progress:
            return None
        from tqdm import tqdm

        return tqdm(
            total=self.file_bytes,
            unit="B",
            unit_scale=True,
            desc=os.path.basename(self.file),
            file=sys.stderr,
            leave=False,
        )

    def metadata_json(self, name: str) -> dict[str, Any]:
        """The ``json`` entry of a metadata record, decoded; {} when absent."""
        raw = self.metadata.get(name, {}).get("json")
        if raw is None:
            return {}
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            raise LogError(f"log {self.file}: metadata '{name}' is not valid JSON") from None
        if not isinstance(value, dict):
            raise LogError(f"log {self.file}: metadata '{name}' is not a JSON object")
        return value

    def read_all(self, topic_filter: Iterable[str] | None = None) -> list[LogMessage]:
        """All messages in a list (tests and small logs only)."""
        return list(self.messages(topic_filter))

