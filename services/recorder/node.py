"""Recorder node: every topic of the robot into one MCAP file (``--record PATH``).

Only messages that validate against their topic's contracts model are stored (each one
bounded in bytes and in its numbers by the contracts); the rest are dropped, counted and
reported as ``invalid_input`` Events like in every other service.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from contracts import MESSAGES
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
    for key, type_name in types.items():
        node.subscribe(key, MESSAGES[type_name])
    bad = 0

    def record(item: tuple[str, bytes]) -> None:
        """Store one payload if it validates as its topic's message (else it is counted and reported)."""
        nonlocal bad
        key, payload = item
        type_name = types.get(key)
        if type_name is None:
            return
        msg = node.decode(key, payload)  # bounded size, schema and physical bounds: contracts.decode
        if msg is None:
            bad += 1
            return
        # contracts bound time to [0, TIME_MAX]: the log time fits MCAP's unsigned 64-bit ns
        writer.write(key, type_name, payload, round(msg.time * 1e9), msg.seq)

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
        node.log(f"wrote {writer.count} messages to {path} ({bad} invalid skipped)")
