"""What a node does with a message it received: decode, judge, hold or route it to its input.

Decoding (and so validation) happens in the node's own thread: a malformed message is dropped,
counted and reported as an ``invalid_input`` Event, never raised. A decoded message is used
only if plausible (:mod:`services.runtime.plausible`); its epoch must be the run's, and a new
run is taken only from the plant's state (``plant/state/*``; a node without that input, the
impedance, from all its live judged inputs agreeing: one silent for a second, its service down
or restarting, has no vote). A message on any other key of another epoch is dropped and
counted as ``foreign_epoch`` (``extra`` of the LoopStats), or held (at most
:data:`PENDING_LIMIT`, :data:`PENDING_AGE` s) if it may be of the plant's next run, and used
once the plant's state brings that run.
"""

from __future__ import annotations

import time
from collections import Counter, deque
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

from pydantic import ValidationError

from contracts import Keys, Message, decode
from contracts.graph import TOPICS, Topic
from services.common.deploy import Rates
from services.runtime.inputs import Input, RawInput
from services.runtime.plausible import PLANT, Limits, RunClock, Verdict

M = TypeVar("M", bound=Message)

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

#: Says one line of the node's (its stderr); publishes one of its Events.
Log = Callable[[str], None]
Emit = Callable[..., None]


def run_clock(rates: Rates, realtime: bool) -> RunClock:
    """A node's clock of the run before it has seen one, with the deployment's plausibility limits."""
    return RunClock(
        Limits(
            rate=rates.plant,
            # a late burst (a starved callback thread, a backlog) is not an attack: a
            # quarter second of slack still stops every forged seq and time that matters
            window=round(PLAUSIBLE_SLACK * rates.plant),
            pace=2.0 if realtime else LOCKSTEP_PACE,
            lead=PLAUSIBLE_SLACK,
            lead_ahead=2.0 * rates.chain_period,
        ),
        realtime,
    )


class Receiver:
    """A node's receiving side: decodes and judges each message, routes it to its :class:`Input`.

    ``keys``, ``dof``, ``rates`` and ``realtime`` are the node's robot and deployment;
    ``inputs`` is its list of inputs (by index, shared); ``extra`` its figures for the next
    LoopStats (shared); ``log`` and ``event`` say what was dropped or resynchronised.
    """

    def __init__(
        self,
        keys: Keys,
        dof: int,
        rates: Rates,
        realtime: bool,
        inputs: list[Input[Any] | RawInput],
        extra: dict[str, float],
        log: Log,
        event: Emit,
    ) -> None:
        self.keys, self.dof = keys, dof
        #: the run's epoch and clock as this node has seen them (:mod:`services.runtime.plausible`)
        self.run = run_clock(rates, realtime)
        self.inputs, self.extra = inputs, extra
        self.log, self.event = log, event
        self.dropped: Counter[str] = Counter()  # invalid messages dropped, by topic
        self.rejected: Counter[str] = Counter()  # implausible messages dropped, by topic and reason
        # messages of a possible next run, held until the plant's state brings it: (input index,
        # key, message, arrival wall time [s]); the topics judged by epoch, and whether one is the plant's
        self._pending: deque[tuple[int, str, Message, float]] = deque()
        self._judged: set[str] = set()
        self._plant_input = False
        self.new_runs = 0  # new runs (a restarted plant) this node resynchronised to
        self.foreign_epoch = 0  # messages dropped for an epoch not the plant's (not from the plant's key)

    def judge_by_epoch(self, topics: Iterable[Topic]) -> None:
        """An input on ``topics`` carries the run's epoch: its messages vote on a new run."""
        keys = [t.key for t in topics]
        self._judged.update(keys)
        self._plant_input |= any(k in PLANT_STATE_TOPICS for k in keys)
        # a node that takes the plant's state follows it alone; one that does not (the
        # impedance) needs every live judged input, each another service's, to agree on a new run
        self.run.quorum = frozenset() if self._plant_input else frozenset(self._judged)

    def own_epoch(self, epoch: int) -> None:
        """This node is the clock (the plant): its runs have ``epoch``; it never adopts another."""
        self.run = RunClock(self.run.limits, self.run.realtime, own_epoch=epoch, quorum=self.run.quorum)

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

    def route(self, index: int, inp: Input[Any], key: str, payload: bytes, wall: float) -> None:
        """Decode a message that arrived at ``wall`` [s] for input number ``index`` and, if it is
        valid and plausible, put it into ``inp`` (or hold it for the plant's next run)."""
        msg = self.decode_as(inp.model, key, payload)
        if msg is None:
            return
        if self._pending:
            self._expire(wall)
        # judged as of its arrival (wall): a backlog routed in a burst is not a stream from the future
        before = self.run.epoch
        verdict = (
            "ok" if msg.own_seq else self.run.judge(msg.epoch, msg.seq, msg.time, msg.leads, wall, self._source(key))
        )
        if verdict == "pending":
            self._hold(index, key, msg, wall)
            return
        if verdict == "new_run":
            self._new_run(key, msg)
        elif verdict == "clock_step":
            self._clock_step(key, msg)
        elif verdict != "ok":
            self._reject(key, msg, verdict)
            return
        if self.run.epoch != before and self._pending:  # a run was adopted: what came of it first goes first
            self._release()
        inp._put(msg, max(0.0, self.run.now(time.monotonic()) - msg.time), wall)

    def _source(self, key: str) -> str:
        """Where a message on ``key`` comes from, for its epoch: PLANT or its topic key."""
        topic = self.keys.topic_of(key)
        return PLANT if topic in PLANT_STATE_TOPICS else topic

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
                f"{WHY[verdict]} (epoch {self.run.epoch}, seq {self.run.seq_max}, "
                f"clock {self.run.now(time.monotonic()):.6g} s): dropped ({n})"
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
            inp = self.inputs[index]
            if msg.epoch != self.run.epoch or not isinstance(inp, Input):
                self._reject(key, msg, "foreign_epoch")
                continue
            verdict = self.run.judge(msg.epoch, msg.seq, msg.time, msg.leads, wall, self._source(key))
            if verdict in ("ok", "clock_step"):
                inp._put(msg, max(0.0, self.run.now(time.monotonic()) - msg.time), wall)
            else:
                self._reject(key, msg, verdict)

    def _new_run(self, key: str, msg: Message) -> None:
        self.new_runs += 1
        for inp in self.inputs:
            if isinstance(inp, Input):
                inp.clear()
        detail = (
            f"new run: epoch {msg.epoch} from {self.keys.topic_of(key)} at seq {msg.seq} (the plant restarted): "
            "the old run's inputs dropped, resynchronising"
        )
        self.log(detail)
        self.event("watchdog", seq=msg.seq, t=msg.time, detail=detail)

    def _clock_step(self, key: str, msg: Message) -> None:
        detail = (
            f"{self.keys.topic_of(key)}: every measurement was ahead of this node's clock for a second: "
            f"its first one came late; clock stepped {self.run.stepped:.3f} s ahead to seq {msg.seq}"
        )
        self.log(detail)
        self.event("watchdog", seq=msg.seq, t=msg.time, detail=detail)
