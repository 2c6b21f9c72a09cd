"""The recorder: standard MCAP on every clean stop, readable to its last chunk when killed,
and it stores only what validates, whatever arrives.

The file tests use the writer directly; the service tests run real processes and real Zenoh
(a router and the recorder service as child processes, this test publishing through its own
Zenoh session) and read the files back with mcap's standard reader.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
from mcap.reader import make_reader
from mcap.records import Schema
from mcap.stream_reader import StreamReader

from contracts import Event, ForceSample, Keys, PlantState, PlantTrace
from leadthrough.sandbox import isolated_deploy
from services.common.deploy import DEFAULT_DEPLOY, load_deploy
from services.common.robot import load_robot
from services.recorder.mcap_file import CHUNK_SIZE, NotFinishedError, RecordingWriter, read_messages
from services.runtime.liveliness import live_on
from services.runtime.session import session_config
from tests.svc_util import wait_router

ROOT = Path(__file__).resolve().parents[1]


def _spawn(*args: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "services.runtime.process", *args],
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )


def _wait_alive(s: zenoh.Session, keys: Keys, name: str, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        live = live_on(s, keys)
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
        wait_router(deploy)
        recorder = _spawn("recorder", "--deploy", str(deploy), "--host", "local", "--record", str(out))
        n = 12000  # ~1.3 MB of ForceSample JSON: several 256 kB chunks
        # as the sensor: the ACL lets only the sensor put ForceSamples
        with zenoh.open(session_config(load_deploy(deploy), "local", mode="client", identity="sensor")) as s:
            _wait_alive(s, keys, "recorder")
            pub = s.declare_publisher(keys.force, congestion_control=zenoh.CongestionControl.BLOCK)
            for i in range(n):
                pub.put(
                    ForceSample(seq=i, time=i * 0.001, force=(1.0, -2.0), valid=True, q=[0.0, 1.0]).model_dump_json()
                )
            deadline = time.monotonic() + 20.0
            while out.stat().st_size < 4 * CHUNK_SIZE and time.monotonic() < deadline:
                time.sleep(0.05)
            recorder.send_signal(signal.SIGKILL)
            recorder.wait(timeout=10)
            pub.undeclare()
        assert recorder.returncode == -signal.SIGKILL
        with pytest.raises(NotFinishedError):  # a killed recorder's file is not passed off as finished
            list(read_messages(out))
        msgs = list(read_messages(out, truncated=True))
        seqs = [m["seq"] for topic, m in msgs if topic == keys.force]
        assert len(seqs) * 150 >= 3 * CHUNK_SIZE  # at least three complete chunks survived
        assert seqs == list(range(len(seqs)))  # a contiguous prefix, in order
        assert all(m["force"] == [1.0, -2.0] for _, m in msgs)
        assert out.read_bytes()[-8:] != b"\x89MCAP0\r\n"  # no closing magic: the file was never finished
        # the schemas went along, so Foxglove can decode it
        schemas: list[Schema] = []
        with open(out, "rb") as f:  # the schemas come with the first chunk: read no further
            for r in StreamReader(f, skip_magic=False).records:
                if isinstance(r, Schema):
                    schemas.append(r)
                    break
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


def _force(i: int) -> bytes:
    return ForceSample(seq=i, time=i * 0.001, force=(1.0, -2.0), valid=True, q=[0.0, 1.0]).model_dump_json().encode()


def _summary_counts(path: Path) -> dict[str, int]:
    """Messages per topic from the file's own summary (mcap's standard, seeking reader)."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    return {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}


@pytest.mark.parametrize("n", [1, 5, 3000])
def test_finished_recording_is_standard_mcap(tmp_path: Path, n: int) -> None:
    """Small or large, a finished file has its summary, footer and closing magic."""
    out = tmp_path / "r.mcap"
    w = RecordingWriter(out, chunk_size=4096)
    for i in range(n):
        w.write("leadthrough/x/sensor/force", "ForceSample", _force(i), i * 10**6, i)
    w.finish()
    assert out.read_bytes()[-8:] == b"\x89MCAP0\r\n"
    assert _summary_counts(out) == {"leadthrough/x/sensor/force": n}
    with open(out, "rb") as f:
        seqs = [json.loads(m.data)["seq"] for _, _, m in make_reader(f).iter_messages()]
    assert seqs == list(range(n))


def test_cut_recording_reads_to_its_last_complete_chunk(tmp_path: Path) -> None:
    """Whatever the byte a writer was killed at, the stream reader gets a prefix of the messages,
    and nothing is lost before the last chunk that reached the disk."""
    out = tmp_path / "r.mcap"
    w = RecordingWriter(out, chunk_size=4096)
    on_disk: list[tuple[int, int]] = []  # (file size, messages written) after each message
    for i in range(400):
        w.write("leadthrough/x/sensor/force", "ForceSample", _force(i), i * 10**6, i)
        on_disk.append((out.stat().st_size, i + 1))
    data = out.read_bytes()  # what a SIGKILL here would leave: every complete chunk
    w.finish()
    # the file grows by one whole chunk at a time: (size, messages in the chunks on disk)
    flushed = {s: n for (s0, _), (s, n) in itertools.pairwise(on_disk) if s > s0}
    assert len(flushed) >= 5 and max(flushed) == len(data)
    cut = tmp_path / "cut.mcap"
    for size in sorted(set(flushed) | {len(data) - 3, len(data) // 2, 100, 9, 0}):
        cut.write_bytes(data[:size])
        seqs = [m["seq"] for _, m in read_messages(cut, truncated=True)]
        assert seqs == list(range(len(seqs)))  # a prefix, in order
        whole = max((n for s, n in flushed.items() if s <= size), default=0)
        begun = min((n for s, n in flushed.items() if s > size), default=len(on_disk))
        assert whole <= len(seqs) <= begun, size  # every complete chunk on disk is read


def test_recorder_stores_only_valid_messages_and_survives_hostile_payloads(tmp_path: Path) -> None:
    """Extreme payloads at the recorder: it keeps running, stores exactly the valid messages,
    reports the others as invalid_input Events and, on SIGTERM, writes a standard MCAP."""
    deploy = isolated_deploy(DEFAULT_DEPLOY, tmp_path)
    keys = Keys(load_robot(load_deploy(deploy).robot_path).name)
    out = tmp_path / "hostile.mcap"
    router = _spawn("router", "--deploy", str(deploy), "--host", "local")
    recorder = None
    hostile = [
        b'{"schema_version":1,"seq":1,"time":1e400,"force":[0,0],"valid":true}',
        b'{"schema_version":1,"seq":2,"time":-1,"force":[0,0],"valid":true}',
        b"[" * 100_000,
        b'{"schema_version":1,"seq":3,"time":0.1,"force":[0,0],"valid":true,"taring":"' + b"x" * 10_000_000 + b'"}',
        b'{"schema_version":1,"seq":4,"time":0.1,"force":[1e308,0],"valid":true}',
        b"not json",
    ]
    state = PlantState(seq=7, time=0.5, q=[0.1, 0.2], qd=[0.0, 0.0], force_raw=(0.0, 0.0), source="fmu")
    trace = PlantTrace(seq=7, time=0.5, states=[state]).model_dump_json()  # states reach it batched
    bad_trace = trace.replace('"q":[0.1,0.2]', '"q":[1e308,1e308]').encode()
    try:
        wait_router(deploy)
        recorder = _spawn("recorder", "--deploy", str(deploy), "--host", "local", "--record", str(out))
        n = 50
        loaded = load_deploy(deploy)
        # each payload under the identity the ACL lets put it: forces and sensor events as the
        # sensor, plant traces as the plant (the ACL, not the recorder, stops the others)
        with (
            zenoh.open(session_config(loaded, "local", mode="client", identity="sensor")) as s,
            zenoh.open(session_config(loaded, "local", mode="client", identity="plant")) as plant,
        ):
            _wait_alive(s, keys, "recorder")
            pub = s.declare_publisher(keys.force, congestion_control=zenoh.CongestionControl.BLOCK)
            for i in range(n):
                pub.put(_force(i))
                if i < len(hostile):
                    pub.put(hostile[i])
            plant.put(keys.of("plant/trace"), bad_trace)
            plant.put(keys.of("plant/trace"), trace)
            s.put(keys.events("sensor"), Event(seq=1, time=0.0, kind="fault", service="sensor").model_dump_json())
            time.sleep(1.5)
            assert recorder.poll() is None  # still running
            pub.undeclare()
        recorder.send_signal(signal.SIGTERM)
        _, err = recorder.communicate(timeout=20)
    finally:
        for p in (recorder, router):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    os.kill(p.pid, signal.SIGKILL)
                    p.wait()
    assert recorder.returncode == 0, err.decode()
    counts = _summary_counts(out)
    invalid = len(hostile) + 1
    assert counts[keys.force] == n and counts[f"{keys.root}/plant/state"] == 1
    # the recorder's own invalid_input events are recorded too, one per rejected payload
    recorded = [m for t, m in read_messages(out) if t == keys.events("recorder") and m["kind"] == "invalid_input"]
    assert len(recorded) == invalid, recorded
    assert any("longer than" in e["detail"] for e in recorded)
    assert any("recursion limit" in e["detail"] or "longer than" in e["detail"] for e in recorded)
    m = re.search(rb"wrote (\d+) messages .* \((\d+) invalid skipped\)", err)
    assert m is not None, err.decode()
    assert int(m.group(1)) == sum(counts.values()) and int(m.group(2)) == invalid
    assert b"Traceback" not in err
