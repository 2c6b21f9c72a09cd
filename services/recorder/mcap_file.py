"""MCAP writing and reading for runs: JSON messages with the contracts' JSON Schemas.

The file is opened unbuffered and written in chunks of ``chunk_size`` bytes, so a recorder
killed mid-run leaves a file readable up to its last complete chunk (read it with
:func:`read_messages`, which stops cleanly at a truncated tail).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from contracts import MESSAGES
from contracts.schemas_export import schema_text

CHUNK_SIZE = 256 * 1024  # bytes: ~0.1 s of a 1 kHz run per chunk


class RecordingWriter:
    """Writes one run's messages into an MCAP file."""

    def __init__(self, path: Path | str, chunk_size: int = CHUNK_SIZE) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: BinaryIO = open(self.path, "wb", buffering=0)  # noqa: SIM115 - closed in finish()
        self._w = Writer(self._f, chunk_size=chunk_size, compression=CompressionType.NONE)
        self._w.start(profile="", library="leadthrough")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.count = 0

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
        """Add one message; ``log_time_ns`` is the message's plant time [ns]."""
        ch = self._channel(topic, type_name)
        self._w.add_message(
            channel_id=ch, log_time=log_time_ns, data=payload, publish_time=log_time_ns, sequence=seq & 0xFFFFFFFF
        )
        self.count += 1

    def finish(self) -> None:
        """Write the summary and close the file."""
        if not self._f.closed:
            self._w.finish()
            self._f.close()


def read_messages(path: Path | str, topics: set[str] | None = None) -> Iterator[tuple[str, dict[str, Any]]]:
    """Yield (topic, decoded JSON) in file order; a truncated file (killed recorder) ends cleanly."""
    with open(path, "rb") as f:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        try:
            for rec in StreamReader(f, skip_magic=False, emit_chunks=False).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    topic = channels[rec.channel_id].topic
                    if topics is None or topic in topics:
                        yield topic, json.loads(rec.data)
        except (McapError, EOFError, ValueError, KeyError, AssertionError):
            return
