"""MCAP writing and reading for runs: JSON messages with the contracts' JSON Schemas.

Every stopped recording is standard MCAP: data, summary (schemas, channels, statistics, chunk
indexes), footer and closing magic, so ``mcap.reader.make_reader(f).get_summary()`` works.
The mcap ``Writer`` wraps an unbuffered file in its own ``BufferedWriter`` and ``finish()``
never flushes it (the tail, footer and magic were lost); here it gets a buffered file of our
own that is flushed after every record batch it writes and closed after ``finish()``. The
writer emits one batch per complete chunk, so a recorder killed mid-run leaves a file that the
stream reader reads up to its last complete chunk (:func:`read_messages` with
``truncated=True``; a finished file needs no tolerance and gets none).
"""

from __future__ import annotations

import io
import json
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from contracts import MESSAGES
from contracts.schemas_export import schema_text

CHUNK_SIZE = 256 * 1024  # bytes: ~0.1 s of a 1 kHz run per chunk


class NotFinishedError(ValueError):
    """An MCAP file without its summary and footer (a recorder that was killed)."""


class _WriteThrough(io.BufferedWriter):
    """A buffered file that hands every write to the OS at once.

    The mcap Writer writes whole records (magic + header, one complete chunk with its message
    indexes, the summary) in one ``write`` each, so what reaches the disk always ends at a
    record boundary, and nothing waits in a buffer that ``Writer.finish()`` would not flush.
    """

    def write(self, b: Any) -> int:
        n = super().write(b)
        self.flush()
        return n


class RecordingWriter:
    """Writes one run's messages into an MCAP file; :meth:`finish` makes it a complete MCAP."""

    def __init__(self, path: Path | str, chunk_size: int = CHUNK_SIZE) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = _WriteThrough(io.FileIO(self.path, "wb"))
        self._w = Writer(self._f, chunk_size=chunk_size, compression=CompressionType.NONE)
        self._w.start(profile="", library="leadthrough")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.count = 0
        self.counts: dict[str, int] = {}  # messages written per topic

    def _channel(self, topic: str, type_name: str) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            sid = self._schemas.get(type_name)
            if sid is None:
                data = schema_text(type_name).encode() if type_name in MESSAGES else b""
                sid = self._w.register_schema(name=type_name, encoding="jsonschema", data=data)
                self._schemas[type_name] = sid
            ch = self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self._channels[topic] = ch
        return ch

    def write(self, topic: str, type_name: str, payload: bytes, log_time_ns: int, seq: int = 0) -> None:
        """Add one message; ``log_time_ns`` is the message's plant time [ns], 0 <= it < 2**64."""
        if not 0 <= log_time_ns < 2**64:
            raise ValueError(f"log time {log_time_ns} ns is outside an MCAP timestamp's range")
        ch = self._channel(topic, type_name)
        self._w.add_message(
            channel_id=ch, log_time=log_time_ns, data=payload, publish_time=log_time_ns, sequence=seq & 0xFFFFFFFF
        )
        self.count += 1
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def finish(self) -> None:
        """Write the last chunk, the summary, the footer and the closing magic; close the file."""
        if not self._f.closed:
            try:
                self._w.finish()
            finally:
                self._f.close()


def finished(path: Path | str) -> bool:
    """True if ``path`` ends with an MCAP footer and closing magic (a cleanly stopped recording)."""
    with open(path, "rb") as f:
        f.seek(0, io.SEEK_END)
        size = f.tell()
        if size < 8 + 29 + 8:
            return False
        f.seek(size - 8)
        return f.read(8) == b"\x89MCAP0\r\n"


def read_messages(
    path: Path | str, topics: set[str] | None = None, *, truncated: bool = False
) -> Iterator[tuple[str, dict[str, Any]]]:
    """Yield (topic, decoded JSON) in file order.

    A finished recording is read with mcap's standard reader (``make_reader``). A file
    without its footer raises :class:`NotFinishedError`, unless ``truncated`` is set (the part
    a killed recorder left): then it is read with mcap's stream reader up to its last
    complete chunk, and only the end of the file stops it.
    """
    if finished(path):
        with open(path, "rb") as f:
            for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
                if topics is None or channel.topic in topics:
                    yield channel.topic, json.loads(message.data)
        return
    if not truncated:
        raise NotFinishedError(f"{path}: not a finished MCAP (no footer; was the recorder killed?)")
    size = Path(path).stat().st_size
    with open(path, "rb") as f:
        channels: dict[int, Channel] = {}
        records = iter(StreamReader(f, skip_magic=False, emit_chunks=False).records)
        while True:
            try:
                rec = next(records)
            except StopIteration:
                return
            except (EndOfFile, struct.error):  # a record cut off by the end of the file
                if f.tell() < size:
                    raise  # not the end: the file is damaged, not truncated
                return
            if isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                topic = channels[rec.channel_id].topic
                if topics is None or topic in topics:
                    yield topic, json.loads(rec.data)
