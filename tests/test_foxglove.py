"""The Foxglove live bridge against a real lockstep system: a WebSocket client (the Foxglove
protocol, subprotocol ``foxglove.sdk.v1``) sees the recording's channels with the contracts' JSON
Schemas and receives plant state and damping messages that validate against them."""

from __future__ import annotations

import asyncio
import json
import signal
import struct
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest

from contracts import DampingCommand, PlantState, decode
from contracts.schemas_export import schema_text
from leadthrough.pendant.foxglove_bridge import recorded_channels
from leadthrough.sandbox import ROOT, free_port, isolated_deploy, start_up, wait_for_line
from services.common.config import DEPLOY_DIR

ROOT_KEY = "leadthrough/fum_scara"


def test_the_bridge_has_the_recordings_channels() -> None:
    ch = recorded_channels(ROOT_KEY)
    assert ch[f"{ROOT_KEY}/plant/state"] == "PlantState"  # unpacked from plant/trace, as recorded
    assert f"{ROOT_KEY}/plant/trace" not in ch and f"{ROOT_KEY}/position/command" not in ch
    assert ch[f"{ROOT_KEY}/supervisor/damping"] == "DampingCommand"
    assert ch[f"{ROOT_KEY}/events/plant"] == "Event" and ch[f"{ROOT_KEY}/stats/pendant"] == "LoopStats"


async def _client(url: str) -> tuple[list[dict[str, Any]], dict[str, list[bytes]]]:
    import websockets

    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"]) as ws:  # type: ignore[list-item]
        channels: list[dict[str, Any]] = []
        while not channels:
            m = json.loads(await asyncio.wait_for(ws.recv(), 10))
            if m["op"] == "advertise":
                channels = m["channels"]
        want = [c for c in channels if c["topic"] in (f"{ROOT_KEY}/plant/state", f"{ROOT_KEY}/supervisor/damping")]
        subs = [{"id": i, "channelId": c["id"]} for i, c in enumerate(want)]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        got: dict[str, list[bytes]] = {c["topic"]: [] for c in want}
        while min(len(v) for v in got.values()) < 20:
            m = await asyncio.wait_for(ws.recv(), 10)
            if isinstance(m, bytes) and m[0] == 0x01:  # message data: opcode, subscription id, log time, payload
                sid, _log_time = struct.unpack_from("<IQ", m, 1)
                got[want[sid]["topic"]].append(m[13:])
        return channels, got


@pytest.mark.slow
def test_foxglove_client_receives_state_and_damping_with_schemas(tmp_path: Path) -> None:
    pytest.importorskip("foxglove")
    pytest.importorskip("websockets")
    deploy = isolated_deploy(DEPLOY_DIR / "single-host.yaml", tmp_path, mode="lockstep")
    run = start_up(deploy, "--duration", "120", "--record", str(tmp_path / "run.mcap"), "--state-dir", str(tmp_path))
    bridge: subprocess.Popen[str] | None = None
    lines: list[str] = []
    try:
        assert run.wait_for("started local/plant", 30), run.text  # the router is up, the certificates made
        port = free_port()
        exe = Path(sys.executable).with_name("leadthrough")
        bridge = subprocess.Popen(
            [str(exe), "foxglove", str(deploy), "--port", str(port)],
            cwd=ROOT,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        proc = bridge

        def _read() -> None:
            assert proc.stderr is not None
            lines.extend(ln.rstrip() for ln in proc.stderr)

        threading.Thread(target=_read, daemon=True).start()
        assert wait_for_line(lines, bridge, "[foxglove] ws://", 30), lines
        channels, got = asyncio.run(_client(f"ws://127.0.0.1:{port}"))
    finally:
        if bridge is not None and bridge.poll() is None:
            bridge.send_signal(signal.SIGTERM)
            bridge.wait(timeout=10)
        run.kill_all()
    by_topic = {c["topic"]: c for c in channels}
    assert set(by_topic) == set(recorded_channels(ROOT_KEY))
    for topic, c in by_topic.items():
        assert c["encoding"] == "json" and c["schemaEncoding"] == "jsonschema", topic
        assert c["schema"] == schema_text(c["schemaName"]), topic  # the contracts' own schema
    states = [decode(PlantState, p, dof=2) for p in got[f"{ROOT_KEY}/plant/state"]]
    damping = [decode(DampingCommand, p, dof=2) for p in got[f"{ROOT_KEY}/supervisor/damping"]]
    assert [s.seq for s in states] == sorted(s.seq for s in states)
    assert states[-1].seq - states[0].seq == len(states) - 1, "every servo cycle, as in a recording"
    assert all(0.0 <= d.kappa <= 1.0 for d in damping)
    assert any("forwarded" in ln for ln in lines), lines


def test_the_layout_in_docs_is_the_generated_one() -> None:
    from leadthrough.pendant.foxglove_layout import LAYOUT_FILE, layout

    assert (ROOT / LAYOUT_FILE).read_text() == layout(), "regenerate: python -m leadthrough.pendant.foxglove_layout"
    text = layout()
    for key in ("plant/state", "supervisor/damping", "sensor/force", "events/supervisor"):
        assert f'\\"{ROOT_KEY}/{key}\\"' in text and f"{ROOT_KEY}/{key}" in recorded_channels(ROOT_KEY)
