"""Recorder node: every topic the message graph routes to it into one MCAP file (``--record PATH``).

The plant's state is one topic ``plant/state`` with a message per servo cycle: it arrives
batched, one ``plant/trace`` per chain period (so the recorder costs the servo loop nothing
per cycle), and is written out state by state. Motor commands are not subscribed: each state
echoes the command the plant applied (``PlantState.applied``), which is what the recording
should show.

Only messages that validate against their topic's contracts model are stored (each one
bounded in bytes and in its numbers by the contracts; a trace's states also have the robot's
joint count, as every consumer of a state demands); the rest are dropped, counted and
reported as ``invalid_input`` Events like in every other service. A trace is validated once:
its states are then written as the very bytes they have in it (:func:`state_texts`) when the
trace is the canonical encoding the plant sends, else each is encoded anew.

No message is lost to the recorder itself: its inputs skip the node's inbox (Zenoh's threads
push them into a channel per input without waiting for the GIL, and the node's thread moves
them into a :class:`~services.runtime.inputs.RawInbox` bounded in bytes: minutes of a run, not
the 20 s of messages the shared inbox holds), taken in batches. What does not reach it (in
realtime Zenoh drops a message rather than stall its publisher: the plant never waits for the
recorder) is counted from the numbering (:mod:`services.recorder.gaps`): ``lost_states``
(plant states: consecutive ``seq`` per epoch, and those the chain's messages prove the plant
ran but that never came) and ``lost_setpoints`` (chain ticks of a source, the impedance or a
replay, without a setpoint, less those the chain says it passed over) in the LoopStats
``extra``, totals since start; a ``fault`` Event at the first loss and then at most every
LOSS_EVENT_EVERY s while more are lost; and the closing line (``wrote N messages ... lost X
plant states, Y setpoints``). A run without loss says 0.

Taught paths: a TeachCommand ``start`` from the pendant opens a second recording,
``taught/<name>.mcap`` beside the run's (the name is checked by the contracts: no path), which
gets every message from then on until ``stop`` (or the end of the run) finishes it; each start
and finish is an Event (``started``/``stopped``, detail ``taught path <file>``). A start while
one is open finishes that one first; an existing file is never overwritten (``-2``, ``-3``...).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from contracts import MESSAGES, DampingCommand, ForceSample, HandCommand, JointSetpoint, LoopStats, Message, PlantTrace
from contracts.fields import VALUE_MAX
from contracts.graph import subscriptions
from contracts.messages import TeachCommand
from services.launcher import RECORDER_GRACE
from services.recorder.gaps import SeqGaps, TickGaps
from services.recorder.mcap_file import RecordingWriter
from services.runtime import shutdown
from services.runtime.inputs import RawInput
from services.runtime.node import RESTART_ENV, Node
from services.runtime.options import ServiceOptions

#: s: on a stop, the recorder goes on taking messages until none has come for LINGER_QUIET,
#: for LINGER_MAX at most, so a run's last messages (in flight when the stop came) are kept
LINGER_QUIET = 0.1
LINGER_MAX = 0.5
#: s after a stop by which the backlog must be written: what is still queued then is left out
#: (and said), so the file gets its summary and footer before the launcher's SIGKILL
STOP_DRAIN = RECORDER_GRACE - 1.5
#: Messages taken from the inbox at once (~10 ms of work).
BATCH = 500
#: s of wall time between two loss Events (the first loss is said at once).
LOSS_EVENT_EVERY = 5.0
#: s of plant time: a replay silent for longer stopped and started again (played twice): not
#: counted as lost.
SETPOINT_RESUME = 2.0
#: Setpoint modes of a replay (its own source: it answers the ticks beside the impedance).
REPLAY_MODES = ("replay", "hold")
#: Where the chain says it passed over a tick in realtime (it takes only the newest message):
#: the service's LoopStats input whose ``skipped`` counts ticks that got no setpoint.
PASSED_OVER = {"sensor": "plant/state/chain", "impedance": "sensor/force", "replay": "plant/state/chain"}
#: s of wall time a missing tick waits for the LoopStats that may say the chain passed over it.
PASSED_OVER_SETTLE = 3.0
#: s of plant time the plant's states may lag the chain's messages on their way here (another
#: route) before the states not come count as lost while the run goes on (at its end: none).
STATE_SLACK = 2.0
#: The chain's messages: each carries the seq of the plant state it answers (proof the plant ran it).
CHAIN_MESSAGES = (ForceSample, DampingCommand, JointSetpoint, HandCommand)


def state_texts(payload: bytes, trace: PlantTrace) -> list[bytes] | None:
    """The JSON text of each of ``trace``'s states, cut out of its validated ``payload``; or None.

    The cuts are exact when the payload has no backslash (every key and string literal, as in
    the plant's canonical encoding), one ``"states"`` key (a repeated one, the last of which
    validation took, cannot hide), its array written ``"states":[{`` and last (the payload ends
    ``}]}``: no other field holds an array of objects), and exactly one ``},{`` between each two
    states: a valid state holds no array of objects and no string with ``},{`` in it (its keys
    are field names, its strings literals), so every ``},{`` is a cut. Each text is then the
    state's own JSON, which validates to the same state. Any other spelling (whitespace, key
    order, escapes) gives None: the caller encodes each state anew.
    """
    if b"\\" in payload or payload.count(b'"states"') != 1 or not payload.endswith(b"}]}"):
        return None
    start = payload.find(b'"states":[{')
    if start < 0:
        return None
    start += len(b'"states":[')
    end = len(payload) - 2
    out: list[bytes] = []
    while True:
        cut = payload.find(b"},{", start, end)
        if cut < 0:
            break
        out.append(payload[start : cut + 1])
        start = cut + 2
    out.append(payload[start:end])
    return out if len(out) == len(trace.states) else None


def taught_file(directory: Path, name: str) -> Path:
    """``directory/<name>.mcap``, or ``<name>-2.mcap``, ``-3``... if taken (never overwritten)."""
    directory.mkdir(parents=True, exist_ok=True)
    p, n = directory / f"{name}.mcap", 1
    while p.exists():
        n += 1
        p = directory / f"{name}-{n}.mcap"
    return p


class Recorder:
    """Validates, writes (the run's file and an open taught path) and accounts every message.

    ``since``: when the recorder started [us since 1970]: a run (epoch) drawn later is counted
    from its first state (seq 0) on, an older one from the first state that came.
    """

    def __init__(self, node: Node, writer: RecordingWriter, base: Path, since: int) -> None:
        self.node = node
        self.writer = writer
        self.base = base
        self.models: dict[RawInput, tuple[type[Message], str]] = {}
        self.taught: list[RecordingWriter] = []  # the open taught path (at most one)
        self.bad = 0  # invalid messages skipped
        self.reencoded = 0  # traces whose states had to be encoded anew (not canonical)
        self.unwritten = 0  # messages still queued when the stop's drain time was up
        every = node.deploy.deploy.rates.chain_every
        self.states = SeqGaps(1, since)
        self.state_slack = round(STATE_SLACK * node.deploy.deploy.rates.plant)
        resume = round(SETPOINT_RESUME * node.deploy.deploy.rates.plant / every)
        self.setpoints = TickGaps(every, resume, PASSED_OVER_SETTLE)
        self.state_topic = f"{node.keys.root}/plant/state"
        self.newest = 0.0  # plant time [s] of the newest state written
        self._said: tuple[int, int, int] = (0, 0, 0)  # losses the last Event said
        self._said_at: float | None = None  # wall time [s] of that Event

    def subscribe(self) -> None:
        """Declare a raw input for every topic the graph routes to the recorder."""
        self.node.use_raw_inbox()
        for t in subscriptions(self.node.name):
            inp = self.node.raw_input(t.key.replace("{service}", "*"))
            self.models[inp] = (MESSAGES[t.message], t.message)

    # ---------------------------------------------------------------- messages
    def handle(self, batch: list[tuple[RawInput, str, bytes]]) -> None:
        """Validate, write and account each message of ``batch`` (in its order)."""
        node, now = self.node, time.monotonic()
        for inp, key, payload in batch:
            model, type_name = self.models[inp]
            if model is PlantTrace:
                self._trace(key, payload)
                continue
            msg = node.decode_as(model, key, payload)  # bounded size, schema, physical bounds
            if msg is None:
                self.bad += 1
                continue
            # contracts bound time to [0, TIME_MAX]: the log time fits MCAP's unsigned 64-bit ns
            self._write(key, type_name, payload, round(msg.time * 1e9), msg.seq)
            if isinstance(msg, CHAIN_MESSAGES):
                self.states.seen(msg.epoch, msg.seq)
            if isinstance(msg, JointSetpoint):
                self.setpoints.received("replay" if msg.mode in REPLAY_MODES else "impedance", msg.epoch, msg.seq, now)
            elif isinstance(msg, LoopStats):
                tick_input = PASSED_OVER.get(msg.service)  # decode_as checked it is the key's sender
                if tick_input is not None and tick_input in msg.inputs:
                    self.setpoints.passed_over(msg.inputs[tick_input].skipped)
            elif isinstance(msg, TeachCommand):
                self._teach(msg)

    def _trace(self, key: str, payload: bytes) -> None:
        """A PlantTrace: one ``plant/state`` message per servo cycle, each state accounted."""
        node = self.node
        msg = node.decode_as(PlantTrace, key, payload)
        if msg is None:
            self.bad += 1
            return
        wrong = next((len(st.q) for st in msg.states if len(st.q) != node.dof), None)
        if wrong is not None:
            self._invalid(key, f"PlantTrace: a state has {wrong} joints, the robot {node.dof}")
            return
        texts = state_texts(payload, msg)
        if texts is None:
            self.reencoded += 1
            texts = [st.model_dump_json().encode() for st in msg.states]
        add = self.states.add
        for st, text in zip(msg.states, texts, strict=True):
            self._write(self.state_topic, "PlantState", text, round(st.time * 1e9), st.seq)
            add(st.epoch, st.seq)
        self.newest = max(self.newest, msg.states[-1].time)

    def _write(self, topic: str, type_name: str, payload: bytes, t_ns: int, seq: int) -> None:
        self.writer.write(topic, type_name, payload, t_ns, seq)
        for w in self.taught:
            w.write(topic, type_name, payload, t_ns, seq)

    def _invalid(self, key: str, why: str) -> None:
        """Drop a message that validated but is not for this robot: counted and reported as
        :meth:`Node.decode_as` does (a flood is counted, not amplified)."""
        node = self.node
        self.bad += 1
        topic = node.keys.topic_of(key)
        node.dropped[topic] += 1
        n = node.dropped[topic]
        detail = f"{topic}: {why} (dropped {n})"
        if n <= 10 or n % 1000 == 0:
            node.log(f"dropped an invalid message: {detail}")
            node.event("invalid_input", detail=detail[:1000])

    # ---------------------------------------------------------------- taught paths
    def finish_taught(self, t: float) -> None:
        """Finish the open taught path, if any (``t``: plant time [s] for its Event)."""
        for w in self.taught:
            w.finish()
            self.node.log(f"taught path: wrote {w.count} messages to {w.path}")
            self.node.event("stopped", t=t, detail=f"taught path {w.path}")
        self.taught.clear()

    def _teach(self, cmd: TeachCommand) -> None:
        self.finish_taught(cmd.time)
        if cmd.action == "start":
            target = taught_file(self.base.parent / "taught", cmd.name).resolve()  # its readers may run elsewhere
            self.taught.append(RecordingWriter(target))
            self.node.log(f"taught path: recording to {target}")
            self.node.event("started", t=cmd.time, detail=f"taught path {target}")

    # ---------------------------------------------------------------- loss accounting
    def losses(self, now: float | None = None) -> tuple[int, int, int]:
        """Plant states and setpoints lost, messages dropped at the full inbox: totals since
        start. ``now``: wall time [s] while the run goes on (states not come yet count once
        STATE_SLACK behind the chain, missing ticks once settled); None: at the end, all."""
        if now is None:
            states, sp = self.states.lost + self.states.tail(), self.setpoints.final()
        else:
            states, sp = self.states.lost + self.states.tail(self.state_slack), self.setpoints.lost(now)
        return states, sp, sum(self.node.overflow.values())

    def report(self, now: float) -> None:
        """Put the loss totals in the LoopStats ``extra``; say a new loss in a ``fault`` Event
        (the first at once, then at most every LOSS_EVENT_EVERY s of wall time ``now``)."""
        node = self.node
        lost = self.losses(now)
        node.extra["lost_states"] = float(min(lost[0], VALUE_MAX))  # forged numbers must not stop the stats
        node.extra["lost_setpoints"] = float(min(lost[1], VALUE_MAX))
        if lost == self._said or not any(lost):
            return
        if self._said_at is not None and now - self._said_at < LOSS_EVENT_EVERY:
            return
        self._said, self._said_at = lost, now
        gap, tail = self.states.newest, self.states.tail(self.state_slack)
        where = f" (newest gap: {gap.count} from seq {gap.first} of epoch {gap.epoch})" if gap is not None else ""
        if tail:
            where += f" ({tail} the chain answered have not come)"
        detail = (
            f"recording lost {lost[0]} plant states{where} and {lost[1]} setpoints so far; "
            f"{lost[2]} messages dropped at its full inbox"
        )
        node.log(detail)
        node.event("fault", t=self.newest, value=float(min(lost[0] + lost[1], VALUE_MAX)), detail=detail[:1000])

    def summary(self) -> str:
        """The closing line's figures."""
        lost = self.losses()
        sp = self.setpoints
        line = (
            f"({self.bad} invalid skipped), lost {lost[0]} plant states, {lost[1]} setpoints "
            f"({sp.missing} ticks without one, {sp.skipped} passed over by the chain), "
            f"{lost[2]} messages at its full inbox"
        )
        if self.unwritten:
            line += f", {self.unwritten} left unwritten at the stop (not written within {STOP_DRAIN:g} s)"
        if self.reencoded:
            line += f", {self.reencoded} traces not in the canonical encoding (their states encoded anew)"
        return line

    # ---------------------------------------------------------------- the loop
    def run(self) -> None:
        """Record until the node stops, then take what is still on its way (:meth:`linger`)."""
        node = self.node
        while node.running:
            self.handle(node.take_raw(0.1, BATCH))
            self.report(time.monotonic())
            node.maybe_publish_stats()
        self.linger()
        self.report(time.monotonic())

    def linger(self) -> None:
        """After a stop: take what still comes until none has for LINGER_QUIET (LINGER_MAX at
        most), then write the backlog queued by then, until STOP_DRAIN after the stop."""
        node, box = self.node, self.node.raw_inbox
        t0 = last = time.monotonic()
        while (left := min(last + LINGER_QUIET, t0 + LINGER_MAX) - time.monotonic()) > 0:
            batch = node.take_raw(left, BATCH)
            if batch:
                self.handle(batch)
                last = time.monotonic()
        backlog = len(box.items) if box is not None else 0
        while backlog > 0 and time.monotonic() - t0 < STOP_DRAIN:
            batch = node.take_raw(0.0, min(BATCH, backlog))
            if not batch:
                break
            self.handle(batch)
            backlog -= len(batch)
        self.unwritten = max(backlog, 0)


def serve(node: Node, opts: ServiceOptions) -> None:
    """Record until shut down; the file is finished on SIGTERM/SIGINT."""
    since = time.time_ns() // 1000  # us, the unit of an epoch
    base = Path(opts.record or f"out/runs/run-{time.strftime('%Y%m%d-%H%M%S')}.mcap")
    path = base
    restart = int(os.environ.get(RESTART_ENV, "0"))
    if restart:  # restarted by the launcher: keep what the killed recorder wrote, go on in a new part
        path = base.with_name(f"{base.stem}.part{restart}{base.suffix}")
    writer = RecordingWriter(path)
    rec = Recorder(node, writer, base, since)
    rec.subscribe()
    node.log(f"recording to {path}")
    try:
        rec.run()
    finally:
        with shutdown.deferred():  # a second signal must not cut the summary and footer short
            rec.finish_taught(node.clock())
            writer.finish()
        node.log(f"wrote {writer.count} messages to {path} {rec.summary()}")
