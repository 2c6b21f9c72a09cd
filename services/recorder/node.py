"""Recorder node: every topic the message graph routes to it into one MCAP file (``--record PATH``).

The plant's state is one topic ``plant/state`` with a message per servo cycle: it arrives
batched, one ``plant/trace`` per chain period (so the recorder costs the servo loop nothing
per cycle), and is written out state by state. Motor commands are not subscribed: each state
echoes the command the plant applied (``PlantState.applied``), which is what the recording
should show.

Only messages that validate against their topic's contracts model are stored (each one
bounded in bytes and in its numbers by the contracts); the rest are dropped, counted and
reported as ``invalid_input`` Events like in every other service.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from contracts import MESSAGES, PlantTrace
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
            model = MESSAGES[type_name]
            while inp.items:
                key, payload = inp.items.popleft()
                msg = node.decode_as(model, key, payload)  # bounded size, schema, physical bounds
                if msg is None:
                    bad += 1
                    continue
                if isinstance(msg, PlantTrace):  # one message per servo cycle, as plant/state
                    topic = f"{node.keys.root}/plant/state"
                    for st in msg.states:
                        writer.write(topic, "PlantState", st.model_dump_json().encode(), round(st.time * 1e9), st.seq)
                    continue
                # contracts bound time to [0, TIME_MAX]: the log time fits MCAP's unsigned 64-bit ns
                writer.write(key, type_name, payload, round(msg.time * 1e9), msg.seq)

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
        node.log(f"wrote {writer.count} messages to {path} ({bad} invalid skipped)")
