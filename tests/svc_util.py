"""Test-only readers of recorded runs (the process and deploy helpers are in :mod:`leadthrough.sandbox`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from services.recorder.mcap_file import read_messages


def load_run(*paths: Path) -> dict[str, dict[int, dict[str, Any]]]:
    """Messages of one or more MCAP parts by key below ``leadthrough/<robot>/`` (e.g.
    'plant/state') and seq; events by arrival order."""
    out: dict[str, dict[int, dict[str, Any]]] = {}
    for p in paths:
        for topic, msg in read_messages(p):
            suffix = topic.split("/", 2)[-1]
            if suffix.startswith("events/"):
                out.setdefault(suffix, {})[len(out.get(suffix, {}))] = msg
            else:
                out.setdefault(suffix, {})[int(msg["seq"])] = msg
    return out


def events(run: dict[str, dict[int, dict[str, Any]]]) -> list[dict[str, Any]]:
    """All recorded events."""
    return [e for topic, msgs in run.items() if topic.startswith("events/") for e in msgs.values()]
