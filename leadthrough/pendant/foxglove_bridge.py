"""``leadthrough foxglove DEPLOY [--port 8765]``: the bus live in Foxglove, on the same channels
as a recording.

A read-only bus client (the ``observer`` identity: it may subscribe, never put) that runs a
Foxglove WebSocket server (``foxglove-sdk``) and publishes every topic the recorder records
(:func:`contracts.graph.subscriptions` of ``recorder``) under the same topic names, JSON with the
contracts' JSON Schemas: the plant's state as ``leadthrough/<robot>/plant/state``, one message
per servo cycle, unpacked from ``plant/trace`` as the recorder does
(:mod:`services.recorder.node`). So the layout in ``docs/foxglove-layout.json`` opens the live
system and a recorded MCAP alike.

Every payload is validated against its topic's contracts model before it is forwarded (bounded
size and numbers); invalid ones are dropped and counted. Nothing is decoded for a channel no
Foxglove client subscribes to, so an idle bridge costs little.
"""

from __future__ import annotations

import queue
import sys
from typing import Any

from pydantic import ValidationError

from contracts import MESSAGES, Keys, PlantTrace, decode
from contracts.graph import SERVICES, subscriptions
from contracts.messages import MAX_PAYLOAD_BYTES
from contracts.schemas_export import schema_text
from services.common.deploy import load_deploy
from services.common.robot import load_robot
from services.runtime import shutdown
from services.runtime.session import session_config

QUEUE_LIMIT = 20_000  # payloads waiting at most; more are dropped and counted


def recorded_channels(root: str) -> dict[str, str]:
    """Full topic name -> message name of every channel a recording has (per-service topics
    expanded for every service; ``plant/trace`` becomes ``plant/state``)."""
    out: dict[str, str] = {}
    for t in subscriptions("recorder"):
        if t.message == "PlantTrace":
            out[f"{root}/plant/state"] = "PlantState"
            continue
        for s in SERVICES if t.per_service else ("",):
            out[f"{root}/{t.key_of(s)}"] = t.message
    return out


def serve(deploy_path: str, host: str | None, bind: str, port: int) -> int:
    """Run the bridge until SIGINT/SIGTERM."""
    import foxglove
    import zenoh

    deploy = load_deploy(deploy_path)
    d = deploy.deploy
    host = host or next(iter(d.hosts))
    if host not in d.hosts:
        print(f"foxglove: {deploy_path}: no host {host!r}; hosts are {', '.join(d.hosts)}", file=sys.stderr)
        return 2
    robot = load_robot(deploy.robot_path)
    keys = Keys(robot.name)
    names = recorded_channels(keys.root)
    schemas = {
        m: foxglove.Schema(name=m, encoding="jsonschema", data=schema_text(m).encode()) for m in set(names.values())
    }
    channels = {
        topic: foxglove.Channel(topic, schema=schemas[m], message_encoding="json") for topic, m in names.items()
    }
    wanted = {f"{keys.root}/{t.key_of('*') if t.per_service else t.key}": t.message for t in subscriptions("recorder")}
    inbox: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
    dropped = [0, 0]  # queue full, invalid

    def on_sample(sample: Any) -> None:
        if inbox.qsize() >= QUEUE_LIMIT:
            dropped[0] += 1
            return
        inbox.put((str(sample.key_expr), sample.payload.to_bytes()[: MAX_PAYLOAD_BYTES + 1]))

    server = foxglove.start_server(name=f"leadthrough {keys.robot}", host=bind, port=port)

    class _Flag:
        running = True

    flag = _Flag()
    shutdown.install(flag)
    with zenoh.open(session_config(deploy, host, mode="client")) as session:
        subs = [session.declare_subscriber(k, on_sample) for k in wanted]
        print(
            f"[foxglove] ws://{bind}:{server.port} ({len(channels)} channels, host {host})", file=sys.stderr, flush=True
        )
        forwarded = 0
        try:
            while flag.running:
                try:
                    key, payload = inbox.get(timeout=0.1)
                except queue.Empty:
                    continue
                forwarded += _forward(keys, channels, key, payload, dropped, robot.dof)
        finally:
            for s in subs:
                s.undeclare()
            server.stop()
    print(f"[foxglove] forwarded {forwarded}, dropped {dropped[0]} (queue full), {dropped[1]} invalid", file=sys.stderr)
    return 0


def _forward(keys: Keys, channels: dict[str, Any], key: str, payload: bytes, dropped: list[int], dof: int) -> int:
    """Validate one bus message and log it on its channel(s); returns how many were logged."""
    topic = keys.topic_of(key)
    if topic == "plant/trace":
        ch = channels[f"{keys.root}/plant/state"]
        model_name = "PlantTrace"
    else:
        ch = channels.get(key)
        if ch is None:
            dropped[1] += 1
            return 0
        model_name = ch.schema_name()
    if not ch.has_sinks():
        return 0  # nobody watches this channel: no decoding
    try:
        msg = decode(MESSAGES[model_name], payload, dof=dof if MESSAGES[model_name].joint_fields else None)
    except ValidationError:
        dropped[1] += 1
        return 0
    if isinstance(msg, PlantTrace):
        for st in msg.states:
            ch.log(st.model_dump_json().encode(), log_time=round(st.time * 1e9))
        return len(msg.states)
    ch.log(payload, log_time=round(msg.time * 1e9))
    return 1
