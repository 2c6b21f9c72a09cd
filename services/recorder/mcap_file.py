"""MCAP writing and reading for runs: JSON messages with the contracts' JSON Schemas.

Every stopped recording is standard MCAP: data, summary (schemas, channels, statistics, chunk
indexes), footer and closing magic, so ``mcap.reader.make_reader(f).get_summary()`` works.
:class:`RecordingWriter` writes the same records as mcap's ``Writer`` (uncompressed chunks with
their CRC, a message index per channel after each chunk, the summary with its offsets and CRC),
built with mcap's record classes except the message records, which it packs itself: one
``struct`` call per message instead of a record object and seven writes, the recorder's
hottest line (several thousand messages per second). Each complete chunk goes to the OS in
one write together with its message indexes, and nothing waits in a buffer, so a recorder
killed mid-run leaves a file that the stream reader reads up to its last complete chunk
(:func:`read_messages` with ``truncated=True``; a finished file needs no tolerance and gets none).
"""

from __future__ import annotations

import io
import json
import struct
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mcap.data_stream import RecordBuilder
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import (
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import StreamReader

from contracts import MESSAGES
from contracts.schemas_export import schema_text

CHUNK_SIZE = 256 * 1024  # bytes: ~0.1 s of a 1 kHz run per chunk
MAGIC = b"\x89MCAP0\r\n"
#: A message record's head: opcode, record length, channel id, sequence, log time, publish time [ns].
_MESSAGE = struct.Struct("<BQHIQQ")
_MESSAGE_FIELDS = 22  # bytes of a message record's fields before its data
#: A chunk record's head: opcode, record length, start and end time [ns], size, CRC, compression
#: (empty: its length 0), then the records' length.
_CHUNK = struct.Struct("<BQQQQII")


class NotFinishedError(ValueError):
    """An MCAP file without its summary and footer (a recorder that was killed)."""


def _record(rec: McapRecord) -> bytes:
    """The bytes of one record (mcap's encoding)."""
    rb = RecordBuilder()
    rec.write(rb)
    return bytes(rb.end())


class RecordingWriter:
    """Writes one run's messages into an MCAP file; :meth:`finish` makes it a complete MCAP."""

    def __init__(self, path: Path | str, chunk_size: int = CHUNK_SIZE) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.chunk_size = chunk_size
        self._f = io.FileIO(self.path, "wb")
        self._pos = 0  # bytes written to the file
        self._schemas: dict[str, Schema] = {}  # by name
        self._channels: dict[str, int] = {}  # topic -> channel id
        self._channel_records: list[Channel] = []
        self._topics: list[str] = [""]  # channel id -> topic
        self._chunk = bytearray()  # the open chunk's records
        self._index: dict[int, list[int]] = {}  # channel id -> [log time, offset in the chunk, ...]
        self._chunk_messages = 0
        self._chunk_t0 = self._chunk_t1 = 0  # the open chunk's first and last log time [ns]
        self._t0 = self._t1 = 0  # the file's
        # the summary's chunk index records, encoded as each chunk is written: bytes, not an
        # object per chunk, so a long recording's index costs its size in memory (~300 B a chunk)
        self._chunk_indexes = bytearray()
        self._chunks = 0
        self._per_channel: list[int] = [0]  # messages per channel id
        self.count = 0
        self._emit(MAGIC + _record(Header(profile="", library="leadthrough")))

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic."""
        return {self._topics[c]: n for c, n in enumerate(self._per_channel) if c}

    def _emit(self, data: bytes | bytearray) -> None:
        """Hand ``data`` to the OS now, whole (a regular file takes it in one write)."""
        view = memoryview(data)
        while view:
            n = self._f.write(view)
            if n is None:
                raise OSError(f"{self.path}: write would block")
            view = view[n:]
        self._pos += len(data)

    def _channel(self, topic: str, type_name: str) -> int:
        schema = self._schemas.get(type_name)
        if schema is None:
            data = schema_text(type_name).encode() if type_name in MESSAGES else b""
            schema = self._schemas[type_name] = Schema(
                id=len(self._schemas) + 1, name=type_name, encoding="jsonschema", data=data
            )
            self._chunk += _record(schema)  # in the data too: a cut file keeps what decodes it
        ch = len(self._channel_records) + 1
        rec = Channel(id=ch, topic=topic, message_encoding="json", schema_id=schema.id, metadata={})
        self._chunk += _record(rec)
        self._channel_records.append(rec)
        self._channels[topic] = ch
        self._topics.append(topic)
        self._per_channel.append(0)
        return ch

    def write(self, topic: str, type_name: str, payload: bytes, log_time_ns: int, seq: int = 0) -> None:
        """Add one message; ``log_time_ns`` is the message's plant time [ns], 0 <= it < 2**64."""
        if not 0 <= log_time_ns < 2**64:
            raise ValueError(f"log time {log_time_ns} ns is outside an MCAP timestamp's range")
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._channel(topic, type_name)
        chunk = self._chunk
        index = self._index.get(ch)
        if index is None:
            index = self._index[ch] = []
        index += (log_time_ns, len(chunk))
        chunk += _MESSAGE.pack(
            Opcode.MESSAGE, _MESSAGE_FIELDS + len(payload), ch, seq & 0xFFFFFFFF, log_time_ns, log_time_ns
        )
        chunk += payload
        if self._chunk_messages == 0:
            self._chunk_t0 = self._chunk_t1 = log_time_ns
        elif log_time_ns < self._chunk_t0:
            self._chunk_t0 = log_time_ns
        elif log_time_ns > self._chunk_t1:
            self._chunk_t1 = log_time_ns
        self._chunk_messages += 1
        self._per_channel[ch] += 1
        self.count += 1
        if len(chunk) > self.chunk_size:
            self._finish_chunk()

    def _finish_chunk(self) -> None:
        """Write the open chunk and its message indexes (one write); nothing if it holds no message."""
        if not self._chunk_messages:
            return
        records = bytes(self._chunk)
        t0, t1 = self._chunk_t0, self._chunk_t1
        head = _CHUNK.pack(
            Opcode.CHUNK, 8 + 8 + 8 + 4 + 4 + 8 + len(records), t0, t1, len(records), zlib.crc32(records), 0
        )
        out = bytearray(head)
        out += struct.pack("<Q", len(records))
        out += records
        chunk_length = len(out)
        offsets: dict[int, int] = {}
        for ch, flat in self._index.items():
            offsets[ch] = self._pos + len(out)
            out += struct.pack(f"<BQHI{len(flat)}Q", Opcode.MESSAGE_INDEX, 6 + 8 * len(flat), ch, 8 * len(flat), *flat)
        self._chunk_indexes += _record(
            ChunkIndex(
                message_start_time=t0,
                message_end_time=t1,
                chunk_start_offset=self._pos,
                chunk_length=chunk_length,
                message_index_offsets=offsets,
                message_index_length=len(out) - chunk_length,
                compression="",
                compressed_size=len(records),
                uncompressed_size=len(records),
            )
        )
        self._chunks += 1
        first = self._chunks == 1
        self._t0, self._t1 = (t0, t1) if first else (min(self._t0, t0), max(self._t1, t1))
        self._emit(out)
        self._chunk = bytearray()
        self._index = {}
        self._chunk_messages = 0

    def finish(self) -> None:
        """Write the last chunk, the summary, the footer and the closing magic; close the file."""
        if self._f.closed:
            return
        try:
            self._finish_chunk()
            self._emit(_record(DataEnd(data_section_crc=0)))
            start = self._pos
            summary = bytearray()
            offsets: list[SummaryOffset] = []
            stats = Statistics(
                message_count=self.count,
                schema_count=len(self._schemas),
                channel_count=len(self._channel_records),
                attachment_count=0,
                metadata_count=0,
                chunk_count=self._chunks,
                message_start_time=self._t0,
                message_end_time=self._t1,
                channel_message_counts={c: n for c, n in enumerate(self._per_channel) if c},
            )
            groups: list[tuple[Opcode, list[Any]]] = [
                (Opcode.SCHEMA, list(self._schemas.values())),
                (Opcode.CHANNEL, self._channel_records),
                (Opcode.STATISTICS, [stats]),
                (Opcode.ATTACHMENT_INDEX, []),
                (Opcode.METADATA_INDEX, []),
            ]
            encoded = [(opcode, b"".join(_record(r) for r in recs)) for opcode, recs in groups]
            encoded.insert(3, (Opcode.CHUNK_INDEX, bytes(self._chunk_indexes)))
            for opcode, group in encoded:
                offsets.append(
                    SummaryOffset(group_opcode=opcode, group_start=start + len(summary), group_length=len(group))
                )
                summary += group
            offset_start = start + len(summary)
            for o in offsets:
                summary += _record(o)
            crc = zlib.crc32(summary)
            crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, start, offset_start), crc)
            self._emit(
                summary
                + _record(Footer(summary_start=start, summary_offset_start=offset_start, summary_crc=crc))
                + MAGIC
            )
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
        return f.read(8) == MAGIC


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
