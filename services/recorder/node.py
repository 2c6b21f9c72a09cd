"""Recorder node: every topic the message graph routes to it into one MCAP file (``--record PATH``).

The plant's state is one topic ``plant/state`` with a message per servo cycle: it arrives
batched, one ``plant/trace`` per chain period (so the recorder costs the servo loop nothing
per cycle), and is written out state by state. Motor commands are not subscribed: each state
echoes the command the plant applied (``PlantState.applied``), which is what the recording
should show.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from pydantic import ValidationError

from contracts import PlantTrace, decode
from contracts.graph import subscriptions
from services.recorder.mcap_file import RecordingWriter
from services.runtime.node import RESTART_ENV, Node, RawInput
from services.runtime.options import ServiceOptions


def serve(node: Node, opts: ServiceOptions) -> None:
    """Record until shut down; the file is finished on SIGTERM/SIGINT."""
    base = Path(opts.record or f"out/runs/run-{time.strftime('%Y%m%d-%H%M%S')}.mcap")
    path = base
    restart = int(os.environ.get(RESTART_ENV, "0"))
    if restart:  # restarted by the launcher: keep what the killed recorder wrote, go on in a new part
        path = base.with_name(f"{base.stem}.part{restart}{base.suffix}")
    inputs: list[tuple[RawInput, str]] = []
    for t in subscriptions(node.name):
        inputs.append((node.raw_input(t.key.replace("{service}", "*")), t.message))
    writer = RecordingWriter(path)
    node.log(f"recording to {path}")
    bad = 0

    def drain() -> None:
        nonlocal bad
        for inp, type_name in inputs:
            while inp.items:
                key, payload = inp.items.popleft()
                if type_name == "PlantTrace":
                    try:
                        trace = decode(PlantTrace, payload, dof=node.dof)
                    except ValidationError:
                        bad += 1
                        continue
                    topic = f"{node.keys.root}/plant/state"
                    for st in trace.states:
                        writer.write(topic, "PlantState", st.model_dump_json().encode(), round(st.time * 1e9), st.seq)
                    continue
                try:
                    seq, t_ns = _header(payload)
                except (ValueError, KeyError, TypeError):
                    bad += 1  # unreadable: not recorded (the receiving service reports it)
                    continue
                writer.write(key, type_name, payload, t_ns, seq)

    try:
        while node.running:
            if node.pump(0.1):
                node.cycles += 1
            drain()
            node.maybe_publish_stats()
        # stopping: write what is still queued (a recorder behind the loop has a backlog)
        while node.pump(0.0):
            pass
        drain()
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
