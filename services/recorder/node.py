"""Recorder node: every topic the message graph routes to it into one MCAP file (``--record PATH``).

The plant's state is one topic ``plant/state`` with a message per servo cycle: it arrives
batched, one ``plant/trace`` per chain period (so the recorder costs the servo loop nothing
per cycle), and is written out state by state. Motor commands are not subscribed: each state
echoes the command the plant applied (``PlantState.applied``), which is what the recording
should show.

Only messages that validate against their topic's contracts model are stored (each one
bounded in bytes and in its numbers by the contracts); the rest are dropped, counted and
reported as ``invalid_input`` Events like in every other service.

Taught paths: a TeachCommand ``start`` from the pendant opens a second recording,
``taught/<name>.mcap`` beside the run's (the name is checked by the contracts: no path), which
gets every message from then on until ``stop`` (or the end of the run) finishes it; each start
and finish is an Event (``started``/``stopped``, detail ``taught path <file>``). A start while
one is open finishes that one first; an existing file is never overwritten (``-2``, ``-3``...).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from contracts import MESSAGES, PlantTrace
from contracts.graph import subscriptions
from contracts.messages import TeachCommand
from services.recorder.mcap_file import RecordingWriter
from services.runtime import shutdown
from services.runtime.node import RESTART_ENV, Node, RawInput
from services.runtime.options import ServiceOptions

#: s: on a stop, the recorder goes on taking messages until none has come for LINGER_QUIET,
#: for LINGER_MAX at most, so a run's last messages (in flight when the stop came) are kept
LINGER_QUIET = 0.1
LINGER_MAX = 0.5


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
    taught: list[RecordingWriter] = []  # the open taught path (at most one)

    def finish_taught(t: float) -> None:
        for w in taught:
            w.finish()
            node.log(f"taught path: wrote {w.count} messages to {w.path}")
            node.event("stopped", t=t, detail=f"taught path {w.path}")
        taught.clear()

    def teach(cmd: TeachCommand) -> None:
        finish_taught(cmd.time)
        if cmd.action == "start":
            target = taught_file(base.parent / "taught", cmd.name).resolve()  # its readers may run elsewhere
            taught.append(RecordingWriter(target))
            node.log(f"taught path: recording to {target}")
            node.event("started", t=cmd.time, detail=f"taught path {target}")

    def write(topic: str, type_name: str, payload: bytes, t_ns: int, seq: int) -> None:
        writer.write(topic, type_name, payload, t_ns, seq)
        for w in taught:
            w.write(topic, type_name, payload, t_ns, seq)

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
                        write(topic, "PlantState", st.model_dump_json().encode(), round(st.time * 1e9), st.seq)
                    continue
                # contracts bound time to [0, TIME_MAX]: the log time fits MCAP's unsigned 64-bit ns
                write(key, type_name, payload, round(msg.time * 1e9), msg.seq)
                if isinstance(msg, TeachCommand):
                    teach(msg)

    try:
        while node.running:
            if node.pump(0.1):
                node.cycles += 1
            drain()
            node.maybe_publish_stats()
        # stopping: write what is queued (a recorder behind the loop has a backlog) and what is
        # still on its way: the plant's last trace, published as it finished the run, may not
        # have reached this process yet when the launcher's stop came
        linger_end = time.monotonic() + LINGER_MAX
        while node.pump(min(LINGER_QUIET, max(0.0, linger_end - time.monotonic()))):
            pass
        drain()
    finally:
        with shutdown.deferred():  # a second signal must not cut the summary and footer short
            finish_taught(node.clock())
            writer.finish()
        node.log(f"wrote {writer.count} messages to {path} ({bad} invalid skipped)")


def taught_file(directory: Path, name: str) -> Path:
    """``directory/<name>.mcap``, or ``<name>-2.mcap``, ``-3``... if taken (never overwritten)."""
    directory.mkdir(parents=True, exist_ok=True)
    p, n = directory / f"{name}.mcap", 1
    while p.exists():
        n += 1
        p = directory / f"{name}-{n}.mcap"
    return p
