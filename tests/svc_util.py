"""Helpers for the tests that run the real distributed system (real processes, real Zenoh)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from services.recorder.mcap_file import read_messages

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
STARTED = re.compile(r"\[up\] started (\S+)/(\S+) pid=(\d+)")


@dataclass
class UpRun:
    """A running ``leadthrough up`` whose stderr is collected line by line."""

    proc: subprocess.Popen[str]
    lines: list[str] = field(default_factory=list)
    pids: dict[str, list[int]] = field(default_factory=dict)  # service -> pids, in start order
    t_start: float = field(default_factory=time.monotonic)
    marks: dict[str, float] = field(default_factory=dict)  # first wall time a text was seen

    def _reader(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append(line.rstrip())
            m = STARTED.search(line)
            if m:
                self.pids.setdefault(m.group(2), []).append(int(m.group(3)))
            for key in ("finished the run", "plant] done", "[up] stopped"):
                if key in line and key not in self.marks:
                    self.marks[key] = time.monotonic()

    def wait_for(self, text: str, timeout: float) -> bool:
        """Wait until a stderr line contains ``text``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(text in ln for ln in self.lines):
                return True
            if self.proc.poll() is not None:
                time.sleep(0.2)
                return any(text in ln for ln in self.lines)
            time.sleep(0.05)
        return False

    def wait(self, timeout: float) -> int:
        """Wait for the launcher to exit; return its code."""
        code = self.proc.wait(timeout=timeout)
        time.sleep(0.1)
        return code

    @property
    def text(self) -> str:
        """All stderr so far."""
        return "\n".join(self.lines)


def start_up(deploy: Path, *args: str) -> UpRun:
    """Start ``leadthrough up DEPLOY ARGS`` (the real console script) in the background."""
    exe = Path(sys.executable).with_name("leadthrough")
    proc = subprocess.Popen(
        [str(exe), "up", str(deploy), *args],
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    run = UpRun(proc)
    threading.Thread(target=run._reader, daemon=True).start()
    return run


def alive(pid: int) -> bool:
    """True if a process with ``pid`` exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except OSError:
        return False


def kill_all(run: UpRun) -> None:
    """Last-resort cleanup after a failed test."""
    if run.proc.poll() is None:
        run.proc.send_signal(signal.SIGTERM)
        try:
            run.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            run.proc.kill()
    for pids in run.pids.values():
        for pid in pids:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


def load_run(*paths: Path) -> dict[str, dict[int, dict[str, Any]]]:
    """Messages of one or more MCAP parts by topic suffix (e.g. 'plant/state') and seq."""
    out: dict[str, dict[int, dict[str, Any]]] = {}
    for p in paths:
        for topic, msg in read_messages(p):
            suffix = "/".join(topic.split("/")[2:])
            if suffix.startswith("events/"):
                out.setdefault(suffix, {})[len(out.get(suffix, {}))] = msg
            else:
                out.setdefault(suffix, {})[int(msg["seq"])] = msg
    return out


def events(run: dict[str, dict[int, dict[str, Any]]]) -> list[dict[str, Any]]:
    """All recorded events."""
    return [e for topic, msgs in run.items() if topic.startswith("events/") for e in msgs.values()]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free now."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def deploy_copy(src: Path, tmp: Path, **replace: str) -> Path:
    """Copy a shipped deploy file into ``tmp`` with its own free router ports (so runs can go on
    beside each other) and absolute robot/gains paths; ``replace`` maps text to new text."""
    text = src.read_text()
    for port in ("7447", "7448"):
        text = text.replace(f"127.0.0.1:{port}", f"127.0.0.1:{free_port()}")
    text = text.replace("robot: robots/", f"robot: {DEPLOY}/robots/").replace(
        "gains: gains.yaml", f"gains: {DEPLOY}/gains.yaml"
    )
    for a, b in replace.items():
        text = text.replace(a, b)
    out = tmp / src.name
    out.write_text(text)
    return out
