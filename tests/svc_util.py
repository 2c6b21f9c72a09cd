"""Test-only readers of recorded runs (the process and deploy helpers are in :mod:`leadthrough.sandbox`).

Recordings are read with mcap's standard reader: a finished file must have its summary, and
the summary's message counts must equal the messages in the file. Only a part the test
itself killed may be read to its last chunk, and it must be named as such.
"""

from __future__ import annotations

import json
import socket
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from services.common.deploy import load_deploy
from services.recorder.mcap_file import read_messages


def back_and_forth(pairs: int) -> str:
    """A scripted operator's scenario: ``pairs`` times 0.1 m out along -x and back, at 0.05 m/s."""
    return """
name: back_and_forth
start_delay: 0.4
hand_speed: 0.05
hold: 0.2
waypoints: [WAYPOINTS]
""".replace("WAYPOINTS", ", ".join(["[-0.1, 0.0], [0.0, 0.0]"] * pairs))


def read_standard(path: Path) -> Iterator[tuple[str, dict[str, Any]]]:
    """(topic, message) of a finished MCAP via ``make_reader``; asserts its summary's counts."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None, f"{path}: no summary"
        seen: Counter[str] = Counter()
        for _, channel, message in reader.iter_messages(log_time_order=False):
            seen[channel.topic] += 1
            yield channel.topic, json.loads(message.data)
    expected = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
    assert dict(seen) == expected, f"{path}: summary counts {expected}, file holds {dict(seen)}"


def load_run(*paths: Path, killed: tuple[Path, ...] = ()) -> dict[str, dict[int, dict[str, Any]]]:
    """Messages of one or more MCAP parts by key below ``leadthrough/<robot>/`` (e.g.
    'plant/state') and seq; events by arrival order. ``killed``: parts whose recorder the test
    SIGKILLed (read to their last complete chunk); every other part must be a finished MCAP."""
    out: dict[str, dict[int, dict[str, Any]]] = {}
    for p in paths:
        msgs = read_messages(p, truncated=True) if p in killed else read_standard(p)
        for topic, msg in msgs:
            suffix = topic.split("/", 2)[-1]
            if suffix.startswith("events/"):
                out.setdefault(suffix, {})[len(out.get(suffix, {}))] = msg
            else:
                out.setdefault(suffix, {})[int(msg["seq"])] = msg
    return out


def events(run: dict[str, dict[int, dict[str, Any]]]) -> list[dict[str, Any]]:
    """All recorded events."""
    return [e for topic, msgs in run.items() if topic.startswith("events/") for e in msgs.values()]


def wait_router(deploy: Path, timeout: float = 20.0) -> None:
    """Wait until the first host's router of ``deploy`` accepts TCP connections (its first listen
    endpoint); raise TimeoutError after ``timeout`` [s]. A router makes its certificates before it
    listens, which takes seconds on a loaded machine: wait for the port, never a fixed time."""
    ep = next(iter(load_deploy(deploy).deploy.hosts.values())).router.listen[0]
    host, port = ep.split("/", 1)[1].rsplit(":", 1)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, int(port)), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise TimeoutError(f"router {ep} did not open within {timeout:.0f} s")
