"""The thin part every service shares: Zenoh session, declared inputs, publishing, statistics.

A node is a short loop over its inputs (dora-rs style)::

    with Node("sensor", deploy, host) as node:
        state = node.input("plant/state/chain")          # a declared topic of contracts.graph
        while node.running:
            st = node.next(state, timeout=0.1)            # the next PlantState, or None
            ...
            node.publish("sensor/force", sample)

Inputs and outputs are the ones the message graph (:mod:`contracts.graph`) declares for the
service; anything else is an error at start-up. Subscriptions push raw payloads from Zenoh's
callback thread into one inbox; decoding (and so validation) happens in the node's own thread,
where a malformed message is dropped, counted and reported as an ``invalid_input`` Event, never
raised. Each :class:`Input` keeps the recent messages of its topic by ``seq``, so a node joins
its inputs to a cycle with :meth:`Input.get` and :meth:`Node.wait` instead of buffers of its own.

A decoded message is used only if plausible (:mod:`services.runtime.plausible`); its epoch
must be the run's, and a new run is taken only from the plant's state (``plant/state/*``; a
node without that input, the impedance, from all its live judged inputs agreeing: one silent
for a second, its service down or restarting, has no vote). A message on any
other key of another epoch is dropped and counted as ``foreign_epoch`` (``extra`` of the
LoopStats), or held (at most :data:`PENDING_LIMIT`, :data:`PENDING_AGE` s) if it may be of the
plant's next run, and used once the plant's state brings that run.

Every node publishes :class:`~contracts.LoopStats` about once a second (cycles, rate, each
input's age on arrival, stale inputs, inbox depth, CPU). SIGTERM and SIGINT clear ``running``
first (:mod:`services.runtime.shutdown`), so the ``with`` block always undeclares and closes
the session (a process that exits with a callback subscriber still declared hangs:
zenoh-python issue 434).
"""

from __future__ import annotations

import gc
import json
import math
import queue
import sys
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from typing import Any, Generic, TypeVar

import zenoh
from pydantic import BaseModel, ValidationError

from contracts import MESSAGES, Event, InputStats, Keys, LoopStats, Message, decode
from contracts.graph import TOPIC_BY_KEY, TOPICS, Topic
from contracts.messages import MAX_PAYLOAD_BYTES
from services.common import security
from services.common.config import ConfigError, load_section
from services.common.deploy import LoadedDeploy
from services.common.robot import RobotConfig, load_robot
from services.runtime import shutdown
from services.runtime.liveliness import live_on
from services.runtime.plausible import PLANT, Limits, RunClock, Verdict

M = TypeVar("M", bound=Message)
C = TypeVar("C", bound=BaseModel)

#: Environment variable the launcher sets on a restarted service: how many times it restarted.
RESTART_ENV = "LEADTHROUGH_RESTART"
#: Messages an inbox holds at most (about 2 s of every input at 1 kHz); more are dropped and counted.
INBOX_LIMIT = 20_000
#: Wall time [s] between two LoopStats of a node.
STATS_INTERVAL = 1.0
#: How many times faster than the wall clock a lockstep plant may plausibly run.
LOCKSTEP_PACE = 20.0
#: How far [s of plant time] a message may run ahead of what a node has seen (and its wall clock).
PLAUSIBLE_SLACK = 0.25
#: Why an implausible message was dropped, for its Event.
WHY: dict[Verdict, str] = {
    "other_epoch": "of another run (epoch)",
    "foreign_epoch": "of another run (epoch) than the plant's: foreign_epoch",
    "seq_jump": "seq jumps ahead of the newest seen",
    "time_ahead": "time ahead of this node's clock",
}
#: The topics of the plant's own state: the only keys a new epoch is taken from.
PLANT_STATE_TOPICS = frozenset(t.key for t in TOPICS if t.message == "PlantState" and t.publishers == ("plant",))
#: Messages of a possible next run (``pending``) a node holds at most, and how long [s of wall
#: time]: until the plant's state brings their epoch; then they are dropped as ``foreign_epoch``.
PENDING_LIMIT = 256
PENDING_AGE = 1.0
#: Payload bytes an inbox holds at most (20 000 messages of ~400 bytes are 8 MB); more are dropped and counted.
INBOX_BYTES = 32 * 1024 * 1024
#: Bytes a :class:`RawInbox` (the recorder's) holds at most, each message counted as its payload
#: plus RAW_ITEM_BYTES: about four minutes of a 1 kHz plant with a 200 Hz chain (~1.1 MB/s).
RAW_INBOX_BYTES = 256 * 1024 * 1024
#: Bytes of Python objects a queued raw message costs besides its payload (tuple, key, bytes header).
RAW_ITEM_BYTES = 128
#: s between two looks at an empty :class:`RawInbox` (its messages wake nobody: no cost per message).
RAW_POLL = 0.02
#: Samples a raw input's Zenoh channel holds until the node moves them into its RawInbox: what
#: comes while the node's thread is away (a garbage collection, a preempted thread holding the
#: GIL; Zenoh's threads push into the channel without the GIL), about 20 s of the recorder's inputs.
RAW_CHANNEL = 20_000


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
    secure_session(c, deploy, mode, identity or (security.router_identity(host) if mode == "router" else None), host)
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


def secure_session(c: zenoh.Config, deploy: LoadedDeploy, mode: str, identity: str | None, host: str) -> None:
    """mTLS with ``identity``'s certificate from ``host``'s certificate folder (made on first use
    if the deploy file says ``security.create``), checked first (its cell's common name, not on
    the deny list); a router runs with its pinned Zenoh id; the deployment's default-deny ACL in
    routers and peers (a client's traffic passes its router's ACL). A router refuses a certs
    folder with a readable ``ca.key`` in it or in its default CA folder ``<certs>-ca`` beside it
    (:func:`~services.common.security.readable_ca_keys`; the development mode only warns). With
    ``security.insecure_no_tls``: nothing, said loudly. See :mod:`services.common.security`."""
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
    robot = load_robot(deploy.robot_path).name
    folder = deploy.own_certs or security.host_dir(deploy.certs_dir, host)
    paths = security.cert_paths(folder, ident)
    if d.security.create:
        security.ensure_certs(deploy.certs_dir, robot, security.plan(d.hosts), host, [ident])
    if mode == "router":
        keys = security.readable_ca_keys(deploy.certs_dir)
        if keys and not d.security.create:
            raise ConfigError(f"{deploy.path}: security.certs: the CA key {keys[0]} is readable: move it offline")
        if d.security.create and keys:
            print(
                f"[security] WARNING {host}: the CA key {keys[0]} is on this machine (security.create: development "
                "only; whoever reads it can mint any identity)",
                file=sys.stderr,
                flush=True,
            )
    for p in (paths.ca, paths.cert, paths.key):
        if not p.is_file():
            raise ConfigError(
                f"{deploy.path}: security.certs: no {p} (make them with `leadthrough certs {deploy.path}` and "
                f"copy {folder.name}/ to host {host})"
            )
    try:
        security.check_own_certificate(paths, robot, ident, folder / security.DENY_FILE)
    except ValueError as exc:
        raise ConfigError(f"{deploy.path}: security.certs: {exc}") from None
    c.insert_json5("transport/link/tls", json.dumps(security.tls_config(paths)))
    if mode == "router":
        c.insert_json5("id", json.dumps(security.router_zid(robot, host)))
    if mode != "client":
        c.insert_json5("access_control", json.dumps(security.acl(Keys(robot).root, list(d.hosts), robot)))


def _matching(pattern: str) -> list[Topic]:
    """Declared topics a key pattern below the root matches (``*``: any one chunk)."""
    parts = pattern.split("/")
    out = []
    for t in TOPICS:
        tp = t.key.split("/")
        if len(tp) == len(parts) and all(p in ("*", q) or q == "{service}" for p, q in zip(parts, tp, strict=True)):
            out.append(t)
    return out


def _percentiles(xs: Sequence[float]) -> tuple[float, float, float]:
    if not xs:
        return (0.0, 0.0, 0.0)
    s = sorted(xs)
    return (s[len(s) // 2], s[min(len(s) - 1, int(0.99 * len(s)))], s[-1])


class Input(Generic[M]):
    """One declared input of a node: the recent messages of a topic pattern, by ``seq``.

    ``keep`` bounds how many seqs it remembers; ``prefer(new, old)`` decides whether a second
    message for the same seq replaces the first (default: yes); ``on_put`` sees every message
    as it arrives. Messages not yet taken by :meth:`Node.next` wait in arrival order.
    """

    def __init__(
        self,
        pattern: str,
        model: type[M],
        keep: int,
        prefer: Callable[[M, M], bool] | None = None,
        on_put: Callable[[M], None] | None = None,
    ) -> None:
        self.pattern = pattern
        self.model = model
        self.keep = keep
        self.prefer = prefer
        self.on_put = on_put
        self._by_seq: dict[int, M] = {}
        self._arrival: dict[int, float] = {}  # seq -> wall time [s] it arrived (this node's clock)
        self._fresh: deque[M] = deque()
        self.newest: M | None = None
        self.received = 0
        self.skipped = 0  # arrived but passed over for a newer one (realtime catching up)
        self.stale = 0  # counted by the node's own rules (e.g. a setpoint too old to use)
        self._ages: list[float] = []

    def _put(self, msg: M, age: float, wall: float = 0.0) -> None:
        self.received += 1
        if self.on_put is not None:
            self.on_put(msg)
        self._ages.append(age)
        old = self._by_seq.get(msg.seq)
        if old is None or self.prefer is None or self.prefer(msg, old):
            self._by_seq[msg.seq] = msg
            self._arrival[msg.seq] = wall
            # the oldest cycles go first, not the first arrivals: a source that lags (in lockstep
            # nothing waits for the impedance while a replay drives) must not push out the newer
            # cycles of another, or which came first would change a deterministic run
            while len(self._by_seq) > self.keep:
                gone = min(self._by_seq)
                del self._by_seq[gone]
                self._arrival.pop(gone, None)
        if self.newest is None or msg.seq >= self.newest.seq:
            self.newest = self._by_seq.get(msg.seq, msg)
        self._fresh.append(msg)
        if len(self._fresh) > 4 * self.keep:
            self._fresh.popleft()
            self.skipped += 1

    def arrived(self, seq: int) -> float | None:
        """Wall time [s, ``time.monotonic``] the kept message of cycle ``seq`` arrived, or None."""
        return self._arrival.get(seq)

    def clear(self) -> None:
        """Forget every message (a new run began: the old run's messages mean nothing now)."""
        self._arrival.clear()
        self._by_seq.clear()
        self._fresh.clear()
        self.newest = None

    def get(self, seq: int) -> M | None:
        """The message of cycle ``seq`` (the preferred one, if several came), or None."""
        return self._by_seq.get(seq)

    def newest_due(self, t: float, admits: Callable[[M], bool] | None = None) -> M | None:
        """The newest message (by seq) whose time has come (``<= t`` [s]) and that ``admits``
        lets through: what applies now, when messages say the time they are for."""
        for s in sorted(self._by_seq, reverse=True):
            m = self._by_seq[s]
            if m.time <= t + 1e-9 and (admits is None or admits(m)):
                return m
        return None

    def seqs(self) -> list[int]:
        """The seqs remembered, in ascending order."""
        return sorted(self._by_seq)

    def items(self) -> list[tuple[int, M]]:
        """(seq, message) of every seq remembered, in ascending seq order."""
        return sorted(self._by_seq.items())

    def take(self, latest: bool) -> M | None:
        """The next message not yet taken (``latest``: the newest, passing over the rest)."""
        if not self._fresh:
            return None
        if latest and len(self._fresh) > 1:
            self.skipped += len(self._fresh) - 1
            m = self._fresh[-1]
            self._fresh.clear()
            return m
        return self._fresh.popleft()

    def window_stats(self) -> InputStats:
        """Statistics since the last call (then reset)."""
        p = _percentiles(self._ages)
        out = InputStats(
            received=len(self._ages),
            age_ms=(p[0] * 1e3, p[1] * 1e3, p[2] * 1e3),
            stale=self.stale,
            skipped=self.skipped,
        )
        self._ages = []
        self.stale = self.skipped = 0
        return out


class RawInput:
    """A raw input (the recorder's, the pendant's): (key, payload) pairs in arrival order.

    Through the node's inbox (:meth:`Node.pump` appends to ``items``, bounded like every
    input), or, declared once the node has a :class:`RawInbox` (:meth:`Node.use_raw_inbox`),
    into that one (``items`` stays empty).
    """

    def __init__(self, pattern: str) -> None:
        self.pattern = pattern
        self.items: deque[tuple[str, bytes]] = deque()
        self.received = 0
        self._counted = 0

    def window_stats(self) -> InputStats:
        """Messages received since the last call (no ages: the payloads are not decoded here)."""
        n, self._counted = self.received - self._counted, self.received
        return InputStats(received=n)


class RawInbox:
    """Raw messages of several inputs in arrival order, bounded in bytes only: the recorder's.

    Its inputs' samples skip the node's inbox: Zenoh's threads push them into a channel per
    subscription (RAW_CHANNEL samples, no Python callback, so no wait for the GIL, which a
    collecting or preempted node thread holds), and the node's thread moves them here
    (:meth:`Node.take_raw`, a few microseconds each) before it takes them in batches: no
    per-message :meth:`Node.pump`. The bound is ``limit`` bytes (payload + RAW_ITEM_BYTES
    each), not the node inbox's INBOX_LIMIT messages (20 s of the recorder's ~1000 messages/s:
    a recorder starved of CPU for longer overruns it), so a recorder behind the run keeps
    minutes of it queued; what exceeds the bound is dropped and counted in ``overflow`` by input pattern
    (the node's: its LoopStats ``dropped`` and its closing line say it). Used by the node's
    thread only.
    """

    def __init__(self, overflow: Counter[str], limit: int = RAW_INBOX_BYTES) -> None:
        self.limit = limit
        self.overflow = overflow
        self.items: deque[tuple[RawInput, str, bytes]] = deque()
        self.held = 0  # bytes queued (payload + RAW_ITEM_BYTES each)

    def put(self, inp: RawInput, key: str, data: bytes) -> None:
        """Queue one message, or drop and count it if the bound is reached."""
        size = len(data) + RAW_ITEM_BYTES
        if self.held + size > self.limit:
            self.overflow[inp.pattern] += 1
            return
        self.held += size
        self.items.append((inp, key, data))

    def take(self, limit: int) -> list[tuple[RawInput, str, bytes]]:
        """Up to ``limit`` queued messages, oldest first (each input's ``received`` counts them)."""
        out: list[tuple[RawInput, str, bytes]] = []
        items, size = self.items, 0
        while items and len(out) < limit:
            item = items.popleft()
            item[0].received += 1
            size += len(item[2]) + RAW_ITEM_BYTES
            out.append(item)
        self.held -= size
        return out


#: s: a garbage-collector pause longer than this is said when the node closes
GC_SAY_ABOVE = 0.002


class GcWatch:
    """Keeps the garbage collector's pauses out of the loop, and measures them.

    A full (generation 2) collection walks every tracked object: with Zenoh, pydantic, numpy
    and the contracts imported that is ~40 000 objects and 25 ms here, longer than the
    heartbeat's 16 ms and 25 servo cycles. :meth:`settle` collects once when start-up is over
    and freezes what survived (``gc.freeze``: moved to a permanent generation that later
    collections skip), so a later full collection walks only what the loop made since, well
    under a millisecond. Each collection's pause is timed (``gc.callbacks``); LoopStats carry
    the window's longest as ``extra["gc_max_ms"]`` and the number as ``extra["gc_count"]``.

    Measured in a 15 s realtime singularity run: 0-3 collections per service (messages are
    freed by reference counting, so few survive to trigger one); the longest 3.0 ms (the
    recorder) without the freeze, 0.5 ms with it. The collector is not what makes the servo
    loop miss deadlines here, but a long-running node no longer risks a 25 ms pause.
    """

    def __init__(self) -> None:
        self.collections = 0
        self.longest = 0.0  # s, over the node's life
        self._window_max = 0.0
        self._window_n = 0
        self._t0 = 0.0
        self._settled = False
        gc.callbacks.append(self._on_gc)

    def _on_gc(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        pause = time.perf_counter() - self._t0
        self.collections += 1
        self._window_n += 1
        self.longest = max(self.longest, pause)
        self._window_max = max(self._window_max, pause)

    def settle(self) -> None:
        """Collect once and freeze the survivors (once per process)."""
        if not self._settled:
            self._settled = True
            gc.collect()
            gc.freeze()
            # the settling collection is not the loop's
            self._window_max, self._window_n, self.longest, self.collections = 0.0, 0, 0.0, 0

    def window(self) -> dict[str, float]:
        """The figures since the last call, for LoopStats: longest pause [ms] and count."""
        out = {"gc_max_ms": self._window_max * 1e3, "gc_count": float(self._window_n)}
        self._window_max, self._window_n = 0.0, 0
        return out

    def close(self) -> None:
        """Stop timing (idempotent)."""
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)


class Node:
    """A service's connection to the bus: session, liveliness token, declared inputs, counters."""

    def __init__(self, name: str, deploy: LoadedDeploy, host: str) -> None:
        self.name = name
        self.deploy = deploy
        self.host = host
        self.robot: RobotConfig = load_robot(deploy.robot_path)
        if self.robot.dof != 2:
            raise ConfigError(f"robot {self.robot.name}: the services support 2-joint arms, got {self.robot.dof}")
        self.keys = Keys(self.robot.name)
        self.dof = self.robot.dof
        self.realtime = deploy.deploy.mode == "realtime"
        self.running = True
        self.dropped: Counter[str] = Counter()
        self.overflow: Counter[str] = Counter()  # messages dropped because the inbox was full
        self.published: Counter[str] = Counter()
        self.extra: dict[str, float] = {}  # service-specific figures for the next LoopStats
        self._inbox: queue.SimpleQueue[tuple[int, str, bytes, float]] = queue.SimpleQueue()
        self.raw_inbox: RawInbox | None = None  # the recorder's raw inputs' own inbox (use_raw_inbox)
        self._raw_keys: dict[int, str | None] = {}  # input index -> its full key (None: a wildcard)
        self._inputs: list[Input[Any] | RawInput] = []
        self._inbox_bytes = [0]  # payload bytes queued (changed under _inbox_lock)
        self._inbox_lock = threading.Lock()
        self._session: zenoh.Session | None = None
        self._pubs: dict[str, zenoh.Publisher] = {}  # by full key
        self._by_topic: dict[str, zenoh.Publisher] = {}  # by topic key (publish's lookup)
        self._subs: dict[int, zenoh.Subscriber[Any]] = {}  # by input index (a paused input has none)
        self._token: zenoh.LivelinessToken | None = None
        self._event_seq = 0
        self._stats_seq = 0
        rates = deploy.deploy.rates
        #: the run's epoch and clock as this node has seen them (:mod:`services.runtime.plausible`)
        self.run = RunClock(
            Limits(
                rate=rates.plant,
                # a late burst (a starved callback thread, a backlog) is not an attack: a
                # quarter second of slack still stops every forged seq and time that matters
                window=round(PLAUSIBLE_SLACK * rates.plant),
                pace=2.0 if self.realtime else LOCKSTEP_PACE,
                lead=PLAUSIBLE_SLACK,
                lead_ahead=2.0 * rates.chain_period,
            ),
            self.realtime,
        )
        self.rejected: Counter[str] = Counter()  # implausible messages dropped, by topic and reason
        # messages of a possible next run, held until the plant's state brings it: (input index,
        # key, message, arrival wall time [s]); the topics judged by epoch, and whether one is the plant's
        self._pending: deque[tuple[int, str, Message, float]] = deque()
        self._judged: set[str] = set()
        self._plant_input = False
        self.new_runs = 0  # new runs (a restarted plant) this node resynchronised to
        self.foreign_epoch = 0  # messages dropped for an epoch not the plant's (not from the plant's key)
        self.cycles = 0
        self._gc = GcWatch()
        self._stats_wall = time.monotonic()
        self._stats_cpu = time.process_time()
        self._stats_cycles = 0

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
            # every publisher this node may need, now: declaring one costs milliseconds, which
            # a first put in the loop (a first Event, the first LoopStats) would add to its cycle
            for t in TOPICS:
                if self.name in t.publishers:
                    self._topic_publisher(t.key)
            self.settle()
            self._token = self._session.liveliness().declare_token(self.keys.alive(self.name))

    def settle(self) -> None:
        """Start-up is over: collect once and freeze what survived (:class:`GcWatch`). Called
        before the node's first wait for input (and by the plant before cycle 0)."""
        self._gc.settle()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent)."""
        self.running = False
        self._gc.close()
        if self._gc.collections and self._gc.longest > GC_SAY_ABOVE:
            self.log(f"gc: {self._gc.collections} collections, the longest {self._gc.longest * 1e3:.1f} ms")
        if sum(self.overflow.values()):
            self.log(f"inbox overflowed: dropped {dict(self.overflow)}")
        for s in self._subs.values():
            s.undeclare()
        self._subs.clear()
        for p in self._pubs.values():
            p.undeclare()
        self._pubs.clear()
        self._by_topic.clear()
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

    # ---------------------------------------------------------------- inputs
    def _declared(self, pattern: str) -> list[Topic]:
        topics = _matching(pattern)
        if not topics:
            raise ConfigError(f"{self.name}: no topic {pattern!r} in the message graph (contracts/graph.py)")
        foreign = [t.key for t in topics if self.name not in t.subscribers]
        if foreign:
            raise ConfigError(f"{self.name}: not a declared subscriber of {', '.join(foreign)} (contracts/graph.py)")
        return topics

    def _subscribe(self, pattern: str, index: int) -> None:
        inp, box = self._inputs[index], self.raw_inbox
        if isinstance(inp, RawInput) and box is not None:
            self._subscribe_raw(index, inp, box)
            return
        inbox = self._inbox
        overflow = self.overflow
        key = f"{self.keys.root}/{pattern}"
        held, lock = self._inbox_bytes, self._inbox_lock

        def _cb(sample: zenoh.Sample) -> None:
            # an over-long payload keeps only its first MAX_PAYLOAD_BYTES + 1 bytes: enough for
            # decode to reject, count and report it, and the inbox stays bounded in bytes
            data = sample.payload.to_bytes()[: MAX_PAYLOAD_BYTES + 1]
            with lock:  # a starved node or a flood: bounded memory, the loss is counted
                if inbox.qsize() >= INBOX_LIMIT or held[0] + len(data) > INBOX_BYTES:
                    overflow[pattern] += 1
                    return
                held[0] += len(data)
            inbox.put((index, str(sample.key_expr), data, time.monotonic()))

        self._subs[index] = self.session.declare_subscriber(key, _cb)

    def input(
        self,
        pattern: str,
        *,
        keep: int = 64,
        prefer: Callable[[Any, Any], bool] | None = None,
        on_put: Callable[[Any], None] | None = None,
    ) -> Input[Any]:
        """Declare an input: topic key ``pattern`` below the robot's root (``*`` for one chunk),
        decoded as the message the graph declares for it (see :class:`Input` for the options)."""
        topics = self._declared(pattern)
        names = {t.message for t in topics}
        if len(names) != 1:
            raise ConfigError(f"{self.name}: {pattern!r} matches topics of different messages {sorted(names)}")
        inp: Input[Any] = Input(pattern, MESSAGES[names.pop()], keep, prefer, on_put)
        if not inp.model.own_seq:
            self._judged.update(t.key for t in topics)
            self._plant_input |= any(t.key in PLANT_STATE_TOPICS for t in topics)
            # a node that takes the plant's state follows it alone; one that does not (the
            # impedance) needs every live judged input, each another service's, to agree on a new run
            self.run.quorum = frozenset() if self._plant_input else frozenset(self._judged)
        self._inputs.append(inp)
        self._subscribe(pattern, len(self._inputs) - 1)
        return inp

    def pause(self, inp: Input[Any]) -> None:
        """Stop receiving ``inp`` until :meth:`resume`: its subscription is undeclared, so its
        messages cost this node nothing (each delivery is ~50 µs of CPU here). What it holds
        stays; what is still in the inbox is routed to it as usual."""
        sub = self._subs.pop(self._inputs.index(inp), None)
        if sub is not None:
            sub.undeclare()

    def resume(self, inp: Input[Any]) -> None:
        """Receive ``inp`` again after :meth:`pause` (nothing of what came meanwhile)."""
        index = self._inputs.index(inp)
        if index not in self._subs:
            self._subscribe(inp.pattern, index)

    def raw_input(self, pattern: str) -> RawInput:
        """Declare a raw input (the recorder, the pendant): payloads are handed over undecoded,
        into the node's :attr:`raw_inbox` once :meth:`use_raw_inbox` made one, else via the inbox."""
        self._declared(pattern)
        inp = RawInput(pattern)
        self._inputs.append(inp)
        self._subscribe(pattern, len(self._inputs) - 1)
        return inp

    def use_raw_inbox(self, limit: int = RAW_INBOX_BYTES) -> RawInbox:
        """Give the raw inputs declared from now on a :class:`RawInbox` of ``limit`` bytes (the recorder's)."""
        if self.raw_inbox is None:
            self.raw_inbox = RawInbox(self.overflow, limit)
        return self.raw_inbox

    def _subscribe_raw(self, index: int, inp: RawInput, box: RawInbox) -> None:
        # a key without a wildcard is the sample's key: no string made per message
        self._raw_keys[index] = None if "*" in inp.pattern else f"{self.keys.root}/{inp.pattern}"
        key = f"{self.keys.root}/{inp.pattern}"
        self._subs[index] = self.session.declare_subscriber(key, zenoh.handlers.FifoChannel(RAW_CHANNEL))

    def _pull_raw(self, box: RawInbox) -> None:
        """Move every sample waiting in the raw inputs' channels into ``box``."""
        for index, fixed in self._raw_keys.items():
            sub = self._subs.get(index)  # None: paused
            if sub is None:
                continue
            inp = self._inputs[index]
            assert isinstance(inp, RawInput)
            while (sample := sub.try_recv()) is not None:
                # an over-long payload keeps only its first MAX_PAYLOAD_BYTES + 1 bytes: enough for
                # decode to reject, count and report it, and the inbox stays bounded in bytes
                box.put(inp, fixed or str(sample.key_expr), sample.payload.to_bytes()[: MAX_PAYLOAD_BYTES + 1])

    def take_raw(self, timeout: float, limit: int = 1000) -> list[tuple[RawInput, str, bytes]]:
        """Up to ``limit`` messages of the :attr:`raw_inbox`, oldest first, waiting up to
        ``timeout`` [s] (in steps of RAW_POLL) for the first; counts them as cycles."""
        if self._token is None:
            self._declare_token()
        box = self.raw_inbox
        if box is None:
            raise RuntimeError(f"{self.name}: take_raw without use_raw_inbox")
        deadline = time.monotonic() + timeout
        self._pull_raw(box)
        while not box.items:
            left = deadline - time.monotonic()
            if left <= 0:
                return []
            time.sleep(min(left, RAW_POLL))
            self._pull_raw(box)
        out = box.take(limit)
        self.cycles += len(out)
        return out

    def clock(self) -> float:
        """This node's estimate of the plant time now [s]: the newest time measured on any
        input (or by the plant itself), advanced by the wall time since then in realtime.
        A message's own time counts only as far as it is plausible (:meth:`RunClock.judge`)."""
        return self.run.now(time.monotonic())

    def own_epoch(self, epoch: int) -> None:
        """This node is the clock (the plant): its runs have ``epoch``; it never adopts another."""
        self.run = RunClock(self.run.limits, self.realtime, own_epoch=epoch, quorum=self.run.quorum)

    def _reject(self, key: str, msg: Message, verdict: Verdict) -> None:
        topic = self.keys.topic_of(key)
        self.rejected[f"{topic}: {verdict}"] += 1
        if verdict == "foreign_epoch":
            self.foreign_epoch += 1
            self.extra["foreign_epoch"] = float(self.foreign_epoch)
        n = self.rejected[f"{topic}: {verdict}"]
        if n <= 10 or n % 1000 == 0:  # a flood is reported, not amplified
            detail = (
                f"{topic}: {type(msg).__name__} epoch {msg.epoch} seq {msg.seq} time {msg.time:.6g} s "
                f"{WHY[verdict]} (epoch {self.run.epoch}, seq {self.run.seq_max}, clock {self.clock():.6g} s): "
                f"dropped ({n})"
            )
            self.log(f"dropped an implausible message: {detail}")
            self.event("invalid_input", detail=detail[:1000])

    def _hold(self, index: int, key: str, msg: Message, wall: float) -> None:
        """Keep a message of a possible next run until the plant's state brings its epoch."""
        self._pending.append((index, key, msg, wall))
        while len(self._pending) > PENDING_LIMIT:
            _, k, m, _ = self._pending.popleft()
            self._reject(k, m, "foreign_epoch")

    def _expire(self, wall: float) -> None:
        """Drop (as ``foreign_epoch``) held messages older than PENDING_AGE [s] or of an epoch
        that cannot be the next run any more."""
        while self._pending and (
            wall - self._pending[0][3] > PENDING_AGE or not self.run.could_begin(self._pending[0][2].epoch, 0)
        ):
            _, k, m, _ = self._pending.popleft()
            self._reject(k, m, "foreign_epoch")

    def _release(self) -> None:
        """A run was adopted: the held messages of its epoch are judged again and used, in the
        order they came; the rest are ``foreign_epoch``."""
        held, self._pending = self._pending, deque()
        for index, key, msg, wall in held:
            inp = self._inputs[index]
            if msg.epoch != self.run.epoch or not isinstance(inp, Input):
                self._reject(key, msg, "foreign_epoch")
                continue
            verdict = self.run.judge(msg.epoch, msg.seq, msg.time, msg.leads, wall, self._source(key))
            if verdict in ("ok", "clock_step"):
                inp._put(msg, max(0.0, self.run.now(time.monotonic()) - msg.time), wall)
            else:
                self._reject(key, msg, verdict)

    def _source(self, key: str) -> str:
        """Where a message on ``key`` comes from, for its epoch: PLANT or its topic key."""
        topic = self.keys.topic_of(key)
        return PLANT if topic in PLANT_STATE_TOPICS else topic

    def _new_run(self, key: str, msg: Message) -> None:
        self.new_runs += 1
        for inp in self._inputs:
            if isinstance(inp, Input):
                inp.clear()
        detail = (
            f"new run: epoch {msg.epoch} from {self.keys.topic_of(key)} at seq {msg.seq} (the plant restarted): "
            "the old run's inputs dropped, resynchronising"
        )
        self.log(detail)
        self.event("watchdog", seq=msg.seq, t=msg.time, detail=detail)

    def pump(self, timeout: float) -> bool:
        """Take one item from the inbox (waiting up to ``timeout`` [s]) and route it to its
        input; False if none came. Waits in slices of at most 0.1 s, checking ``running``."""
        if self._token is None:
            self._declare_token()
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            try:
                index, key, payload, wall = (
                    self._inbox.get(timeout=min(left, 0.1)) if left > 0 else self._inbox.get_nowait()
                )
                with self._inbox_lock:
                    self._inbox_bytes[0] -= len(payload)
                break
            except queue.Empty:
                if left <= 0.1 or not self.running:
                    return False
        inp = self._inputs[index]
        if isinstance(inp, RawInput):
            inp.items.append((key, payload))
            inp.received += 1
            return True
        msg = self.decode_as(inp.model, key, payload)
        if msg is None:
            return True
        if self._pending:
            self._expire(wall)
        # judged as of its arrival (wall): a backlog routed in a burst is not a stream from the future
        before = self.run.epoch
        verdict = (
            "ok" if msg.own_seq else self.run.judge(msg.epoch, msg.seq, msg.time, msg.leads, wall, self._source(key))
        )
        if verdict == "pending":
            self._hold(index, key, msg, wall)
            return True
        if verdict == "new_run":
            self._new_run(key, msg)
        elif verdict == "clock_step":
            detail = (
                f"{self.keys.topic_of(key)}: every measurement was ahead of this node's clock for a second: "
                f"its first one came late; clock stepped {self.run.stepped:.3f} s ahead to seq {msg.seq}"
            )
            self.log(detail)
            self.event("watchdog", seq=msg.seq, t=msg.time, detail=detail)
        elif verdict != "ok":
            self._reject(key, msg, verdict)
            return True
        if self.run.epoch != before and self._pending:  # a run was adopted: what came of it first goes first
            self._release()
        inp._put(msg, max(0.0, self.run.now(time.monotonic()) - msg.time), wall)
        return True

    def route_pending(self) -> None:
        """Route every item waiting in the inbox to its input, without waiting for more."""
        if self._token is not None and self._inbox.empty():  # the usual case, each servo cycle
            return
        for _ in range(INBOX_LIMIT):
            if not self.pump(0.0):
                break

    def wait(self, ready: Callable[[], bool], timeout: float) -> bool:
        """Route inbox items until ``ready()`` holds or ``timeout`` [s] passes; return ``ready()``."""
        deadline = time.monotonic() + timeout
        while not ready():
            left = deadline - time.monotonic()
            if left <= 0 or not self.running or not self.pump(left):
                return ready()
        return True

    def next(self, inp: Input[M], timeout: float, latest: bool = False) -> M | None:
        """The next message of ``inp`` not yet taken (``latest``: the newest, skipping a backlog),
        or None after ``timeout`` [s]; counts a cycle and publishes LoopStats when due."""
        deadline = time.monotonic() + timeout
        if latest:  # route whatever waits in the inbox first: a backlog is passed over, not replayed
            self.route_pending()
        while True:
            m = inp.take(latest)
            if m is not None:
                self.cycles += 1
                self.maybe_publish_stats()
                return m
            left = deadline - time.monotonic()
            self.maybe_publish_stats()
            if left <= 0 or not self.running:
                return None
            self.pump(left)

    def decode_as(self, model: type[M], key: str, payload: bytes) -> M | None:
        """Validate ``payload``; on failure count it, publish an Event and return None.

        A message on a service's own stream (``events/<service>``, ``stats/<service>``) whose
        ``service`` field names another is dropped too: the key, which the ACL binds to the
        sender's certificate, says who sent it, and a payload may not claim otherwise."""
        try:
            msg = decode(model, payload, dof=self.dof if model.joint_fields else None)
        except ValidationError as exc:
            first = exc.errors()[0]
            why = f"{model.__name__}: {'.'.join(str(p) for p in first['loc'])}: {first['msg']}"
        else:
            claimed = getattr(msg, "service", None)
            if claimed is None or claimed == self.keys.sender_of(key):
                return msg
            why = f"{model.__name__}: service {str(claimed)[:64]!r} on another service's key"
        topic = self.keys.topic_of(key)
        self.dropped[topic] += 1
        n = self.dropped[topic]
        detail = f"{topic}: {why} (dropped {n})"
        if n <= 10 or n % 1000 == 0:  # a flood is reported, not amplified: the count says the rest
            self.log(f"dropped an invalid message: {detail}")
            self.event("invalid_input", detail=detail[:1000])
        return None

    # ---------------------------------------------------------------- outputs
    def publisher(self, key: str) -> zenoh.Publisher:
        """A real-time-priority, express publisher for the full ``key`` (cached).

        Congestion control: BLOCK in lockstep (no message may be lost: the run is
        deterministic); DROP in realtime, so a subscriber that falls behind (the recorder,
        starved of CPU) loses messages instead of stalling the control loop.
        """
        pub = self._pubs.get(key)
        if pub is None:
            cc = zenoh.CongestionControl.DROP if self.realtime else zenoh.CongestionControl.BLOCK
            pub = self.session.declare_publisher(
                key, congestion_control=cc, priority=zenoh.Priority.REAL_TIME, express=True
            )
            self._pubs[key] = pub
        return pub

    def publish(self, topic_key: str, msg: BaseModel) -> None:
        """Publish ``msg`` as JSON on declared topic ``topic_key`` (its own stream for per-service topics)."""
        pub = self._by_topic.get(topic_key)
        if pub is None:
            pub = self._topic_publisher(topic_key)
        if isinstance(msg, Message) and msg.epoch != self.run.epoch:  # every output is of this node's run
            msg = msg.model_copy(update={"epoch": self.run.epoch})
        pub.put(msg.model_dump_json())
        self.published[topic_key] += 1

    def _topic_publisher(self, topic_key: str) -> zenoh.Publisher:
        """The publisher of declared topic ``topic_key`` (this node's own stream of a per-service one)."""
        t = TOPIC_BY_KEY.get(topic_key)
        if t is None or self.name not in t.publishers:
            raise ConfigError(f"{self.name}: not a declared publisher of {topic_key!r} (contracts/graph.py)")
        pub = self._by_topic[topic_key] = self.publisher(self.keys.of(topic_key, self.name))
        return pub

    def event(self, kind: str, *, seq: int | None = None, t: float | None = None, **fields: Any) -> None:
        """Publish an Event from this service (``t``: plant time [s], default :meth:`clock`)."""
        self._event_seq += 1
        tt = self.clock() if t is None else t
        ev = Event.model_validate(
            {
                "epoch": self.run.epoch,
                "seq": self._event_seq if seq is None else seq,
                "time": tt,
                "kind": kind,
                "service": self.name,
                **fields,
            }
        )
        self.publish("events/{service}", ev)

    def maybe_publish_stats(self) -> None:
        """Publish LoopStats if ``STATS_INTERVAL`` has passed (:meth:`next` calls it; a clock calls it itself)."""
        now = time.monotonic()
        window = now - self._stats_wall
        if window < STATS_INTERVAL:
            return
        cpu = time.process_time()
        cycles = self.cycles - self._stats_cycles
        inputs = {i.pattern: i.window_stats() for i in self._inputs}
        self._stats_seq += 1
        stats = LoopStats(
            epoch=self.run.epoch,
            seq=self._stats_seq,
            time=max(self.clock(), 0.0),
            service=self.name,
            window_s=window,
            rate_hz=cycles / window,
            cycles=cycles,
            inputs=inputs,
            published=dict(self.published),
            inbox_depth=self._inbox.qsize() + (len(self.raw_inbox.items) if self.raw_inbox is not None else 0),
            dropped=sum(self.dropped.values()) + sum(self.overflow.values()) + sum(self.rejected.values()),
            cpu_percent=100.0 * (cpu - self._stats_cpu) / window,
            extra={k: v for k, v in {**self.extra, **self._gc.window()}.items() if math.isfinite(v)},
        )
        self._stats_wall, self._stats_cpu, self._stats_cycles = now, cpu, self.cycles
        self.publish("stats/{service}", stats)

    def log(self, text: str) -> None:
        """One line to stderr, prefixed with the service name."""
        print(f"[{self.name}] {text}", file=sys.stderr, flush=True)


def wait_alive(node: Node, services: Sequence[str], timeout: float) -> list[str]:
    """Wait until every service in ``services`` holds its liveliness token; return those missing."""
    deadline = time.monotonic() + timeout
    missing = list(services)
    while missing and time.monotonic() < deadline and node.running:
        live = live_on(node.session, node.keys, 0.5)
        missing = [s for s in services if s not in live]
        if missing:
            time.sleep(0.05)
    return missing
