"""Isolated runs of the real system, for experiments, tests and benchmarks alike.

:func:`isolated_deploy` copies a deploy file for one run: its robot and gains paths made
absolute, every router port replaced by a free one (so runs on one machine never meet), and
the given settings applied. :func:`start_up` runs ``leadthrough up`` on such a file as a child
process and collects its stderr (:class:`UpRun`).
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from services.common.config import DEPLOY_DIR
from services.common.deploy import load_deploy

ROOT = DEPLOY_DIR.parent
STARTED = re.compile(r"\[up\] started (\S+)/(\S+) pid=(\d+)")
Mode = Literal["lockstep", "realtime"]
PlantKind = Literal["fmu", "board"]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that is free now (for a run's own board emulator)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def isolated_deploy(
    src: Path | str,
    out_dir: Path,
    *,
    mode: Mode | None = None,
    plant: PlantKind | None = None,
    isolate: bool = True,
    overrides: Mapping[str, Any] | None = None,
) -> Path:
    """A copy of deploy file ``src`` in ``out_dir`` for one run; returns its path.

    Robot and gains paths become absolute; ``mode`` and ``plant`` are set if given (``plant:
    board`` also points the copy at a board emulator on a free UDP port, which the launcher
    starts); with ``isolate`` every router port is replaced by a free one; ``overrides`` are
    top-level keys merged in last (a mapping value is merged one level deep, e.g.
    ``{"board": {"address": "127.0.0.1:5000"}}``). The source is validated first, so errors
    name the original file.
    """
    src = Path(src).resolve()
    load_deploy(src)
    data: dict[str, Any] = yaml.safe_load(src.read_text())
    if mode is not None:
        data["mode"] = mode
    if plant is not None:
        data["plant"] = plant
    if data.get("plant") == "board" and (plant == "board" or isolate):
        data["board"] = {**data.get("board", {}), "address": f"127.0.0.1:{free_udp_port()}", "emulator": True}
    for key, default in (("robot", "robots/fum_scara.yaml"), ("gains", "gains.yaml")):
        data[key] = str((src.parent / data.get(key, default)).resolve())
    if isolate:
        ports: dict[str, str] = {}

        def _swap(ep: str) -> str:
            head, sep, port = ep.rpartition(":")
            if not sep or not port.isdigit():
                return ep
            ports.setdefault(port, str(free_port()))
            return f"{head}:{ports[port]}"

        for h in data["hosts"].values():
            r = h["router"]
            r["listen"] = [_swap(e) for e in r.get("listen", [])]
            r["connect"] = [_swap(e) for e in r.get("connect", [])]
    for key, value in (overrides or {}).items():
        if isinstance(value, Mapping) and isinstance(data.get(key), dict):
            data[key] = {**data[key], **value}
        else:
            data[key] = value
    out_dir.mkdir(parents=True, exist_ok=True)
    dst = out_dir / f"deploy-{src.stem}.yaml"
    dst.write_text(yaml.safe_dump(data, sort_keys=False))
    load_deploy(dst)
    return dst


def plain_tcp_source(out_dir: Path, src: Path | str = DEPLOY_DIR / "single-host.yaml") -> Path:
    """A copy of single-host deploy file ``src`` whose router listens on plain TCP with
    ``security.insecure_no_tls`` (no certificates, no access control), for the runs that show
    what an unsecured bus lets through; pass it to :func:`isolated_deploy` (which picks a free
    port). Robot and gains paths become absolute."""
    src = Path(src).resolve()
    data: dict[str, Any] = yaml.safe_load(src.read_text())
    data["hosts"]["local"]["router"]["listen"] = ["tcp/127.0.0.1:7447"]
    data["security"] = {"insecure_no_tls": True}
    for key in ("robot", "gains"):
        data[key] = str((src.parent / data[key]).resolve())
    out_dir.mkdir(parents=True, exist_ok=True)
    dst = out_dir / f"plain-{src.stem}.yaml"
    dst.write_text(yaml.safe_dump(data, sort_keys=False))
    return dst


def wait_for_line(lines: list[str], proc: subprocess.Popen[str], text: str, timeout: float) -> bool:
    """Wait until one of ``lines`` (a child's stderr, collected by a reader thread) contains
    ``text``; False after ``timeout`` [s] or once ``proc`` ended without it."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if any(text in ln for ln in lines):
            return True
        if proc.poll() is not None:
            time.sleep(0.2)
            return any(text in ln for ln in lines)
        time.sleep(0.01)
    return False


def _proc_state(pid: int) -> str:
    """``R``/``S``/``D``... and the kernel function a process waits in, from /proc."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        wchan = Path(f"/proc/{pid}/wchan").read_text().strip() or "-"
    except OSError:
        return "gone"
    return f"{state}, waiting in {wchan}"


class UpTimeoutError(subprocess.TimeoutExpired):
    """``leadthrough up`` did not exit in time: what still runs, and what it said last."""

    def __init__(self, exc: subprocess.TimeoutExpired, run: UpRun) -> None:
        super().__init__(exc.cmd, exc.timeout)
        left = [
            f"{name} pid={pid} ({_proc_state(pid)})" for name, pids in run.pids.items() for pid in pids if alive(pid)
        ]
        self.detail = (
            f"leadthrough up (pid {run.proc.pid}, {_proc_state(run.proc.pid)}) did not exit within "
            f"{exc.timeout:g} s; its children still running: {', '.join(left) or 'none'}; its last lines:\n"
            + "\n".join(run.lines[-40:])
        )

    def __str__(self) -> str:
        return self.detail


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
        return wait_for_line(self.lines, self.proc, text, timeout)

    def wait(self, timeout: float) -> int:
        """Wait for the launcher to exit; return its code. On a timeout the error says which of
        its children still run (their state and kernel wait channel) and its last lines."""
        try:
            code = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired as exc:
            raise UpTimeoutError(exc, self) from None
        time.sleep(0.1)
        return code

    @property
    def text(self) -> str:
        """All stderr so far."""
        return "\n".join(self.lines)

    def kill_all(self) -> None:
        """Last-resort cleanup: stop the launcher, then SIGKILL any child it left."""
        terminate(self.proc, 5.0)
        for pids in self.pids.values():
            for pid in pids:
                if alive(pid):
                    os.kill(pid, signal.SIGKILL)


def start_up(deploy: Path, *args: str, new_session: bool = False) -> UpRun:
    """Start ``leadthrough up DEPLOY ARGS`` (the real console script) in the background;
    ``new_session``: as the leader of its own session and process group, like a command in a
    terminal (``os.killpg(run.proc.pid, SIGINT)`` is then a terminal's Ctrl-C)."""
    exe = Path(sys.executable).with_name("leadthrough")
    proc = subprocess.Popen(
        [str(exe), "up", str(deploy), *args],
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=new_session,
    )
    run = UpRun(proc)
    threading.Thread(target=run._reader, daemon=True).start()
    return run


def terminate(proc: subprocess.Popen[Any], grace: float, kill_wait: float | None = 0.0) -> None:
    """Stop ``proc`` if it still runs: SIGTERM, then SIGKILL if it outlives ``grace`` [s]; after a
    SIGKILL wait up to ``kill_wait`` [s] for it to go (0: do not wait; None: as long as it takes).
    A process that outlives ``kill_wait`` raises :class:`subprocess.TimeoutExpired`."""
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        proc.kill()
        if kill_wait is None or kill_wait > 0.0:
            proc.wait(timeout=kill_wait)


def alive(pid: int) -> bool:
    """True if a process with ``pid`` exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except OSError:
        return False
