"""The recorder service: a SIGKILLed recorder leaves an MCAP readable up to its last chunk.

Real processes and real Zenoh: a router and the recorder service run as child processes; this
test publishes through its own Zenoh session, kills the recorder with SIGKILL mid-stream, and
reads the file back.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import zenoh
from mcap.exceptions import McapError
from mcap.records import Schema
from mcap.stream_reader import StreamReader

from contracts import ForceSample, Keys
from leadthrough.sandbox import isolated_deploy
from services.common.deploy import DEFAULT_DEPLOY, load_deploy
from services.common.robot import load_robot
from services.recorder.mcap_file import CHUNK_SIZE, read_messages
from services.runtime.node import session_config

ROOT = Path(__file__).resolve().parents[1]


def _spawn(*args: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "services.runtime.process", *args],
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )


def _wait_port(deploy: Path, timeout: float = 10.0) -> None:
    import socket

    ep = next(iter(load_deploy(deploy).deploy.hosts.values())).router.listen[0]
    host, port = ep.split("/", 1)[1].rsplit(":", 1)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, int(port)), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise TimeoutError(f"router {ep} did not open")


def _wait_alive(s: zenoh.Session, keys: Keys, name: str, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        live = {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in s.liveliness().get(keys.all_alive) if r.ok is not None}
        if name in live:
            return
        time.sleep(0.1)
    raise TimeoutError(f"{name} did not come up")


def test_recorder_killed_mid_run_leaves_a_readable_file(tmp_path: Path) -> None:
    deploy = isolated_deploy(DEFAULT_DEPLOY, tmp_path)
    keys = Keys(load_robot(load_deploy(deploy).robot_path).name)
    out = tmp_path / "killed.mcap"
    router = _spawn("router", "--deploy", str(deploy), "--host", "local")
    recorder = None
    try:
        _wait_port(deploy)
        recorder = _spawn("recorder", "--deploy", str(deploy), "--host", "local", "--record", str(out))
        n = 12000  # ~1.3 MB of ForceSample JSON: several 256 kB chunks
        # as the sensor: the ACL lets only the sensor put ForceSamples
        with zenoh.open(session_config(load_deploy(deploy), "local", mode="client", identity="sensor")) as s:
            _wait_alive(s, keys, "recorder")
            pub = s.declare_publisher(keys.force, congestion_control=zenoh.CongestionControl.BLOCK)
            for i in range(n):
                pub.put(ForceSample(seq=i, time=i * 0.001, force=(1.0, -2.0), valid=True).model_dump_json())
            deadline = time.monotonic() + 20.0
            while out.stat().st_size < 4 * CHUNK_SIZE and time.monotonic() < deadline:
                time.sleep(0.05)
            recorder.send_signal(signal.SIGKILL)
            recorder.wait(timeout=10)
            pub.undeclare()
        assert recorder.returncode == -signal.SIGKILL
        msgs = list(read_messages(out))
        seqs = [m["seq"] for topic, m in msgs if topic == keys.force]
        assert len(seqs) * 150 >= 3 * CHUNK_SIZE  # at least three complete chunks survived
        assert seqs == list(range(len(seqs)))  # a contiguous prefix, in order
        assert all(m["force"] == [1.0, -2.0] for _, m in msgs)
        assert out.read_bytes()[-8:] != b"\x89MCAP0\r\n"  # no closing magic: the file was never finished
        # the schemas went along, so Foxglove can decode it
        schemas: list[Schema] = []
        with open(out, "rb") as f, contextlib.suppress(McapError):  # the truncated tail ends it
            for r in StreamReader(f, skip_magic=False).records:
                if isinstance(r, Schema):
                    schemas.append(r)
        assert any(sc.name == "ForceSample" and json.loads(sc.data)["title"] == "ForceSample" for sc in schemas)
    finally:
        for p in (recorder, router):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    os.kill(p.pid, signal.SIGKILL)
                    p.wait()
