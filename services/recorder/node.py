"""Recorder node: every topic of the robot into one MCAP file (``--record PATH``)."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from contracts.graph import SERVICES
from services.recorder.mcap_file import RecordingWriter, topic_types
from services.runtime.node import RESTART_ENV, Node
from services.runtime.options import ServiceOptions


def serve(node: Node, opts: ServiceOptions) -> None:
    """Record until shut down; the file is finished on SIGTERM/SIGINT."""
    base = Path(opts.record or f"out/runs/run-{time.strftime('%Y%m%d-%H%M%S')}.mcap")
    path = base
    restart = int(os.environ.get(RESTART_ENV, "0"))
    if restart:  # restarted by the launcher: keep what the killed recorder wrote, go on in a new part
        path = base.with_name(f"{base.stem}.part{restart}{base.suffix}")
    types = topic_types(node.keys, SERVICES)
    writer = RecordingWriter(path)
    node.log(f"recording to {path}")
    for key in types:
        node.subscribe(key, None)
    bad = 0

    def record(item: tuple[str, bytes]) -> None:
        nonlocal bad
        key, payload = item
        type_name = types.get(key)
        if type_name is None:
            return
        try:
            seq, t_ns = _header(payload)
        except (ValueError, KeyError, TypeError):
            bad += 1  # unreadable: not recorded (the receiving service reports it)
            return
        writer.write(key, type_name, payload, t_ns, seq)

    try:
        while node.running:
            item = node.next_raw(0.1)
            if item is not None:
                record(item)
        # stopping: write what is still queued (a recorder behind the loop has a backlog)
        while (item := node.next_raw(0.0)) is not None:
            record(item)
    finally:
        writer.finish()
        node.log(f"wrote {writer.count} messages to {path} ({bad} unreadable skipped)")


_PREFIX = b'{"schema_version":1,"seq":'


def _header(payload: bytes) -> tuple[int, int]:
    """(seq, time [ns]) of a contracts message. The contracts serialise ``schema_version``,
    ``seq`` and ``time`` first, so a slice is read instead of parsing the whole JSON (this
    runs for every message on the bus); anything else falls back to ``json.loads``."""
    if payload.startswith(_PREFIX):
        i = payload.find(b',"time":', len(_PREFIX))
        end = payload.find(b",", i + 8)
        if i > 0 and end > 0:
            return int(payload[len(_PREFIX) : i]), int(float(payload[i + 8 : end]) * 1e9)
    head = json.loads(payload)
    return int(head["seq"]), int(float(head["time"]) * 1e9)
