"""The thin part every service shares: Zenoh session, inbox, publishing, shutdown.

A node is a short loop over its inputs (dora-rs style)::

    with Node("sensor", deploy, host) as node:
        node.subscribe(node.keys.plant_state, PlantState)
        while node.running:
            msg = node.next(timeout=0.1)      # (key, message) or None; bad payloads are counted
            ...
            node.publish(node.keys.force, sample)

Subscriptions push raw payloads from Zenoh's callback thread into one queue; decoding (and
so validation) happens in the node's own thread, where a malformed message is dropped,
counted, and reported as an ``invalid_input`` Event, never raised. SIGTERM and SIGINT become
SystemExit, so the ``with`` block always undeclares and closes the session (a process that
exits with a callback subscriber still declared hangs: zenoh-python issue 434).
"""

from __future__ import annotations

import json
import queue
import sys
import time
from collections import Counter
from collections.abc import Sequence
from typing import Any, TypeVar

import zenoh
from pydantic import BaseModel, ValidationError

from contracts import Event, Keys, Message, decode
from services.common import security
from services.common.config import ConfigError, load_section
from services.common.deploy import LoadedDeploy
from services.common.robot import RobotConfig, load_robot
from services.runtime import shutdown

M = TypeVar("M", bound=Message)
C = TypeVar("C", bound=BaseModel)

#: Environment variable the launcher sets on a restarted service: how many times it restarted.
RESTART_ENV = "LEADTHROUGH_RESTART"
#: Messages an inbox holds at most (about 2 s of every input at 1 kHz); more are dropped and counted.
INBOX_LIMIT = 20_000


def _endpoint_host(endpoint: str) -> str:
    """``tcp/127.0.0.1:7447`` -> ``tcp/127.0.0.1``."""
    proto, _, rest = endpoint.partition("/")
    host = rest.rsplit(":", 1)[0]
    return f"{proto}/{host}"


def session_config(deploy: LoadedDeploy, host: str, mode: str = "peer", identity: str | None = None) -> zenoh.Config:
    """Zenoh config for a service (``peer``, connecting to its host's router) or a ``router``.

    ``identity``: whose certificate the session presents (default: ``router-<host>`` for a
    router, else the read-only ``observer``); see :func:`secure_session`.
    """
    d = deploy.deploy
    if host not in d.hosts:
        raise KeyError(f"{deploy.path}: hosts: no host named {host!r}; hosts are {sorted(d.hosts)}")
    router = d.hosts[host].router
    c = zenoh.Config()
    secure_session(c, deploy, mode, identity or (security.router_identity(host) if mode == "router" else None))
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", json.dumps(d.scouting_multicast))
    if mode == "router":
        c.insert_json5("listen/endpoints", json.dumps(router.listen))
        c.insert_json5("connect/endpoints", json.dumps(router.connect))
    else:
        c.insert_json5("connect/endpoints", json.dumps(router.listen))
        if mode == "peer":
            c.insert_json5("listen/endpoints", json.dumps([f"{_endpoint_host(router.listen[0])}:0"]))
    return c


def secure_session(c: zenoh.Config, deploy: LoadedDeploy, mode: str, identity: str | None) -> None:
    """mTLS with ``identity``'s certificate (made on first use if the deploy file says
    ``security.create``), and the deployment's default-deny ACL in routers and peers (a client's
    traffic passes its router's ACL). With ``security.insecure_no_tls``: nothing, said loudly."""
    d = deploy.deploy
    if d.security.insecure_no_tls:
        print(
            f"WARNING [{identity or mode}] {deploy.path}: security.insecure_no_tls: plain TCP, no authentication, "
            "no access control: anyone who reaches a router can move the robot",
            file=sys.stderr,
            flush=True,
        )
        return
    ident = identity or security.OBSERVER
    paths = security.cert_paths(deploy.certs_dir, ident)
    if d.security.create:
        routers = {h: hc.router.listen for h, hc in d.hosts.items()}
        security.ensure_certs(deploy.certs_dir, routers, [ident])
    for p in (paths.ca, paths.cert, paths.key):
        if not p.is_file():
            raise ConfigError(
                f"{deploy.path}: security.certs: no {p} (make them with `leadthrough certs {deploy.path} "
                f"--out {deploy.certs_dir}`)"
            )
    c.insert_json5("transport/link/tls", json.dumps(security.tls_config(paths)))
    if mode != "client":
        robot = load_robot(deploy.robot_path).name
        c.insert_json5("access_control", json.dumps(security.acl(Keys(robot).root, list(d.hosts))))


class Node:
    """A service's connection to the bus: session, liveliness token, inbox and counters."""

    def __init__(self, name: str, deploy: LoadedDeploy, host: str) -> None:
        self.name = name
        self.deploy = deploy
        self.host = host
        self.robot: RobotConfig = load_robot(deploy.robot_path)
        if self.robot.dof != 2:
            raise ConfigError(f"robot {self.robot.name}: the services support 2-joint arms, got {self.robot.dof}")
        self.keys = Keys(self.robot.name)
        self.dof = self.robot.dof
        self.running = True
        self.dropped: Counter[str] = Counter()
        self.overflow: Counter[str] = Counter()  # messages dropped because the inbox was full
        self._inbox: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
        self._types: dict[str, type[Message]] = {}
        self._session: zenoh.Session | None = None
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._subs: list[zenoh.Subscriber[Any]] = []
        self._token: zenoh.LivelinessToken | None = None
        self._event_seq = 0

    def gains(self, section: str, model: type[C]) -> C:
        """This service's own ``section`` of the gains file, validated as ``model``."""
        return load_section(self.deploy.gains_path, section, model)

    def require_joints(self, field: str, n: int) -> None:
        """Raise :class:`ConfigError` unless the gains file's ``field`` has one entry per joint."""
        if n != self.dof:
            raise ConfigError(f"{self.deploy.gains_path}: {field}: has {n} entries for {self.dof} joints")

    # ---------------------------------------------------------------- lifecycle
    def __enter__(self) -> Node:
        shutdown.install(self)
        self._session = zenoh.open(session_config(self.deploy, self.host, identity=self.name))
        return self

    def _declare_token(self) -> None:
        # Declared when the node first waits for input, i.e. after its subscriptions: whoever
        # waits for this token (the plant, before cycle 0) then reaches those subscribers too.
        if self._token is None and self._session is not None:
            self._token = self._session.liveliness().declare_token(self.keys.alive(self.name))

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent)."""
        self.running = False
        if sum(self.overflow.values()):
            self.log(f"inbox overflowed: dropped {dict(self.overflow)}")
        for s in self._subs:
            s.undeclare()
        self._subs.clear()
        for p in self._pubs.values():
            p.undeclare()
        self._pubs.clear()
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        if self._session is not None:
            self._session.close()
            self._session = None

    @property
    def session(self) -> zenoh.Session:
        """The open Zenoh session."""
        if self._session is None:
            raise RuntimeError("node is not open: use it in a `with` block")
        return self._session

    # ---------------------------------------------------------------- I/O
    def subscribe(self, key: str, model: type[Message] | None) -> None:
        """Route samples on ``key`` into the inbox, to be decoded as ``model`` (None: raw bytes)."""
        if model is not None:
            self._types[key] = model
        inbox = self._inbox
        overflow = self.overflow

        def _cb(sample: zenoh.Sample) -> None:
            if inbox.qsize() >= INBOX_LIMIT:  # a starved node: bounded memory, the loss is counted
                overflow[key] += 1
                return
            inbox.put((str(sample.key_expr), sample.payload.to_bytes()))

        self._subs.append(self.session.declare_subscriber(key, _cb))

    def next_raw(self, timeout: float) -> tuple[str, bytes] | None:
        """Next raw (key, payload) from the inbox, or None after ``timeout`` [s] or on shutdown.

        Waits in slices of at most 0.1 s: a signal handler that clears ``running`` does not
        interrupt a blocked queue wait (the wait resumes), so the flag is checked between slices.
        """
        if self._token is None:
            self._declare_token()
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            try:
                return self._inbox.get(timeout=min(left, 0.1)) if left > 0 else self._inbox.get_nowait()
            except queue.Empty:
                if left <= 0.1 or not self.running:
                    return None

    def next(self, timeout: float) -> tuple[str, Message] | None:
        """Next decoded (key, message), or None after ``timeout`` [s]; invalid payloads are dropped."""
        deadline = time.monotonic() + timeout
        while True:
            item = self.next_raw(max(0.0, deadline - time.monotonic()))
            if item is None:
                return None
            key, payload = item
            msg = self.decode(key, payload)
            if msg is not None:
                return key, msg
            if time.monotonic() >= deadline:
                return None

    def decode(self, key: str, payload: bytes) -> Message | None:
        """Validate ``payload`` for ``key``; on failure count it, publish an Event and return None."""
        model = self._types.get(key)
        if model is None:
            return None
        try:
            return decode(model, payload, dof=self.dof if model.joint_fields else None)
        except ValidationError as exc:
            self.dropped[key] += 1
            first = exc.errors()[0]
            loc = ".".join(str(p) for p in first["loc"])
            n = self.dropped[key]
            detail = f"{key}: {model.__name__}: {loc}: {first['msg']} (dropped {n})"
            if n <= 10 or n % 1000 == 0:
                self.log(f"dropped an invalid message: {detail}")
            self.event("invalid_input", detail=detail[:1000])
            return None

    def publisher(self, key: str) -> zenoh.Publisher:
        """A real-time-priority, express publisher for ``key`` (cached).

        Congestion control: BLOCK in lockstep (no message may be lost: the run is
        deterministic); DROP in realtime, so a subscriber that falls behind (the recorder,
        starved of CPU) loses messages instead of stalling the control loop.
        """
        pub = self._pubs.get(key)
        if pub is None:
            cc = (
                zenoh.CongestionControl.BLOCK if self.deploy.deploy.mode == "lockstep" else zenoh.CongestionControl.DROP
            )
            pub = self.session.declare_publisher(
                key,
                congestion_control=cc,
                priority=zenoh.Priority.REAL_TIME,
                express=True,
            )
            self._pubs[key] = pub
        return pub

    def publish(self, key: str, msg: BaseModel) -> None:
        """Publish a message as JSON on ``key``."""
        self.publisher(key).put(msg.model_dump_json())

    def event(self, kind: str, *, seq: int | None = None, t: float = 0.0, **fields: Any) -> None:
        """Publish an Event from this service."""
        self._event_seq += 1
        ev = Event.model_validate(
            {"seq": self._event_seq if seq is None else seq, "time": t, "kind": kind, "service": self.name, **fields}
        )
        self.publish(self.keys.events(self.name), ev)

    def log(self, text: str) -> None:
        """One line to stderr, prefixed with the service name."""
        print(f"[{self.name}] {text}", file=sys.stderr, flush=True)


def wait_alive(node: Node, services: Sequence[str], timeout: float) -> list[str]:
    """Wait until every service in ``services`` holds its liveliness token; return those missing."""
    deadline = time.monotonic() + timeout
    missing = list(services)
    while missing and time.monotonic() < deadline and node.running:
        live = set()
        for reply in node.session.liveliness().get(node.keys.all_alive, timeout=0.5):
            if reply.ok is not None:
                live.add(str(reply.ok.key_expr).rsplit("/", 1)[-1])
        missing = [s for s in services if s not in live]
        if missing:
            time.sleep(0.05)
    return missing
