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
callback thread into one inbox (:mod:`services.runtime.inbox`); decoding, validation and the
plausibility rules happen in the node's own thread (:mod:`services.runtime.receive`). Each
:class:`~services.runtime.inputs.Input` keeps the recent messages of its topic by ``seq``, so
a node joins its inputs to a cycle with :meth:`Input.get` and :meth:`Node.wait` instead of
buffers of its own.

Every node publishes :class:`~contracts.LoopStats` about once a second (cycles, rate, each
input's age on arrival, stale inputs, inbox depth, CPU). SIGTERM and SIGINT clear ``running``
first (:mod:`services.runtime.shutdown`), so the ``with`` block always undeclares and closes
the session: use a node only in a ``with`` block (a process that exits with a callback
subscriber still declared hangs: zenoh-python issue 434).
"""

from __future__ import annotations

import math
import sys
import time
from collections import Counter
from collections.abc import Callable
from typing import Any, TypeVar

import zenoh
from pydantic import BaseModel

from contracts import MESSAGES, Event, Keys, Message
from contracts.graph import Topic
from services.common.config import ConfigError, load_section
from services.common.deploy import LoadedDeploy
from services.common.robot import RobotConfig, load_robot
from services.runtime import shutdown
from services.runtime.gcwatch import GC_SAY_ABOVE, GcWatch
from services.runtime.inbox import INBOX_LIMIT, Inbox
from services.runtime.inputs import RAW_INBOX_BYTES, Input, RawInbox, RawInput, matching
from services.runtime.outputs import Outputs
from services.runtime.plausible import RunClock
from services.runtime.receive import Receiver
from services.runtime.session import session_config
from services.runtime.stats import StatsWindow

M = TypeVar("M", bound=Message)
C = TypeVar("C", bound=BaseModel)

#: Environment variable the launcher sets on a restarted service: how many times it restarted.
RESTART_ENV = "LEADTHROUGH_RESTART"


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
        self.overflow: Counter[str] = Counter()  # messages dropped because the inbox was full
        self._out = Outputs(name, self.keys, self.realtime)
        self.published = self._out.published  # messages published, by topic key
        self.extra: dict[str, float] = {}  # service-specific figures for the next LoopStats
        self._inputs: list[Input[Any] | RawInput] = []
        self._inbox = Inbox(self.keys.root, self.overflow)
        self._rx = Receiver(
            self.keys, self.dof, deploy.deploy.rates, self.realtime, self._inputs, self.extra, self.log, self.event
        )
        self.dropped = self._rx.dropped  # invalid messages dropped, by topic (a raw input's owner counts its own)
        self._session: zenoh.Session | None = None
        self._token: zenoh.LivelinessToken | None = None
        self._event_seq = 0
        self.cycles = 0
        self._gc = GcWatch()
        self._stats = StatsWindow()

    @property
    def run(self) -> RunClock:
        """The run's epoch and clock as this node has seen them (:mod:`services.runtime.plausible`)."""
        return self._rx.run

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
        self._session = self._out.session = zenoh.open(session_config(self.deploy, self.host, identity=self.name))
        return self

    def _declare_token(self) -> None:
        # Declared when the node first waits for input, i.e. after its subscriptions: whoever
        # waits for this token (the plant, before cycle 0) then reaches those subscribers too.
        if self._token is None and self._session is not None:
            self._out.declare_all()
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
        if self._token is not None:  # the node ran: its last window's counts are not lost
            try:
                self._publish_stats(time.monotonic())
            except (zenoh.ZError, ValueError) as exc:  # the bus is going, or a figure out of range
                self.log(f"the last LoopStats was not sent: {exc}")
        self._gc.close()
        if self._gc.collections and self._gc.longest > GC_SAY_ABOVE:
            self.log(f"gc: {self._gc.collections} collections, the longest {self._gc.longest * 1e3:.1f} ms")
        if sum(self.overflow.values()):
            self.log(f"inbox overflowed: dropped {dict(self.overflow)}")
        self._inbox.close()
        self._out.close()
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        if self._session is not None:
            self._session.close()
            self._session = self._out.session = None

    @property
    def session(self) -> zenoh.Session:
        """The open Zenoh session."""
        if self._session is None:
            raise RuntimeError("node is not open: use it in a `with` block")
        return self._session

    # ---------------------------------------------------------------- inputs
    def _declared(self, pattern: str) -> list[Topic]:
        topics = matching(pattern)
        if not topics:
            raise ConfigError(f"{self.name}: no topic {pattern!r} in the message graph (contracts/graph.py)")
        foreign = [t.key for t in topics if self.name not in t.subscribers]
        if foreign:
            raise ConfigError(f"{self.name}: not a declared subscriber of {', '.join(foreign)} (contracts/graph.py)")
        return topics

    def _add(self, inp: Input[Any] | RawInput) -> None:
        self._inputs.append(inp)
        self._inbox.subscribe(self.session, len(self._inputs) - 1, inp)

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
            self._rx.judge_by_epoch(topics)
        self._add(inp)
        return inp

    def pause(self, inp: Input[Any]) -> None:
        """Stop receiving ``inp`` until :meth:`resume`: its subscription is undeclared, so its
        messages cost this node nothing (each delivery costs tens of µs of CPU). What it holds
        stays; what is still in the inbox is routed to it as usual."""
        self._inbox.unsubscribe(self._inputs.index(inp))

    def resume(self, inp: Input[Any]) -> None:
        """Receive ``inp`` again after :meth:`pause` (nothing of what came meanwhile)."""
        index = self._inputs.index(inp)
        if index not in self._inbox.subs:
            self._inbox.subscribe(self.session, index, inp)

    def raw_input(self, pattern: str) -> RawInput:
        """Declare a raw input (the recorder, the pendant): payloads are handed over undecoded,
        into the node's :attr:`raw_inbox` once :meth:`use_raw_inbox` made one, else via the inbox."""
        self._declared(pattern)
        inp = RawInput(pattern)
        self._add(inp)
        return inp

    @property
    def raw_inbox(self) -> RawInbox | None:
        """The raw inputs' own inbox (:meth:`use_raw_inbox`), or None."""
        return self._inbox.raw

    def use_raw_inbox(self, limit: int = RAW_INBOX_BYTES) -> RawInbox:
        """Give the raw inputs declared from now on a :class:`RawInbox` of ``limit`` bytes (the recorder's)."""
        if self._inbox.raw is None:
            self._inbox.raw = RawInbox(self.overflow, limit)
        return self._inbox.raw

    def take_raw(self, timeout: float, limit: int = 1000) -> list[tuple[RawInput, str, bytes]]:
        """Up to ``limit`` messages of the :attr:`raw_inbox`, oldest first, waiting up to
        ``timeout`` [s] for the first; counts them as cycles."""
        if self._token is None:
            self._declare_token()
        box = self._inbox.raw
        if box is None:
            raise RuntimeError(f"{self.name}: take_raw without use_raw_inbox")
        out = self._inbox.take_raw(box, self._inputs, timeout, limit)
        self.cycles += len(out)
        return out

    def clock(self) -> float:
        """This node's estimate of the plant time now [s]: the newest time measured on any
        input (or by the plant itself), advanced by the wall time since then in realtime.
        A message's own time counts only as far as it is plausible (:meth:`RunClock.judge`)."""
        return self.run.now(time.monotonic())

    @property
    def new_runs(self) -> int:
        """New runs (a restarted plant) this node resynchronised to."""
        return self._rx.new_runs

    def own_epoch(self, epoch: int) -> None:
        """This node is the clock (the plant): its runs have ``epoch``; it never adopts another."""
        self._rx.own_epoch(epoch)

    def pump(self, timeout: float) -> bool:
        """Take one item from the inbox (waiting up to ``timeout`` [s]) and route it to its
        input; False if none came. Waits in slices of at most 0.1 s, checking ``running``."""
        if self._token is None:
            self._declare_token()
        item = self._inbox.get(timeout, self)
        if item is None:
            return False
        index, key, payload, wall = item
        inp = self._inputs[index]
        if isinstance(inp, RawInput):
            inp.items.append((key, payload))
            inp.received += 1
        else:
            self._rx.route(index, inp, key, payload, wall)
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
        """Validate ``payload``; on failure count it, publish an Event and return None (see
        :meth:`Receiver.decode_as <services.runtime.receive.Receiver.decode_as>`)."""
        return self._rx.decode_as(model, key, payload)

    # ---------------------------------------------------------------- outputs
    def publisher(self, key: str) -> zenoh.Publisher:
        """A real-time-priority, express publisher for the full ``key`` (cached; see
        :meth:`Outputs.publisher <services.runtime.outputs.Outputs.publisher>`)."""
        return self._out.publisher(key)

    def publish(self, topic_key: str, msg: BaseModel) -> None:
        """Publish ``msg`` as JSON on declared topic ``topic_key`` (its own stream for per-service topics)."""
        if isinstance(msg, Message) and msg.epoch != self.run.epoch:  # every output is of this node's run
            msg = msg.model_copy(update={"epoch": self.run.epoch})
        self._out.put(topic_key, msg.model_dump_json())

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
        if self._stats.due(now):
            self._publish_stats(now)

    def _publish_stats(self, now: float) -> None:
        """Close the statistics window at wall time ``now`` [s] and publish its LoopStats."""
        rx = self._rx
        stats = self._stats.close(
            now,
            self.cycles,
            epoch=self.run.epoch,
            time=max(self.clock(), 0.0),
            service=self.name,
            inputs={i.pattern: i.window_stats() for i in self._inputs},
            published=dict(self.published),
            inbox_depth=self._inbox.depth(),
            dropped=sum(rx.dropped.values()) + sum(self.overflow.values()) + sum(rx.rejected.values()),
            extra={k: v for k, v in {**self.extra, **self._gc.window()}.items() if math.isfinite(v)},
        )
        self.publish("stats/{service}", stats)

    def log(self, text: str) -> None:
        """One line to stderr, prefixed with the service name."""
        print(f"[{self.name}] {text}", file=sys.stderr, flush=True)
