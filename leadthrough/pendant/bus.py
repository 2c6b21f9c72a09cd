"""The pendant's side of the bus: one more client, identity ``pendant`` (its own certificate and
ACL, generated from :mod:`contracts.graph` like every service's).

It reads what the graph gives it (the chain's plant state, force, damping, setpoints, the
simulated hand, every service's Events and LoopStats) and publishes only its own controls
(``pendant/stop``, ``pendant/hand``, ``pendant/teach``, ``pendant/supervisor``) and its own
events and stats. :class:`PendantBus` runs in the main thread (the node's shutdown handling
needs it); the web server, in another thread, reads :attr:`PendantBus.snapshot` (a new dict
each time: no lock needed to read it) and hands requests over through :meth:`PendantBus.submit`
(a queue the bus loop drains every few milliseconds).

The hand target goes out at most every :data:`HAND_PERIOD` of wall time (the newest one
wins); a page that stops sending while the button is held is let go by the operator service
itself (its target goes stale), and a closed connection sends a release at once.
"""

from __future__ import annotations

import collections
import math
import queue
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Generic, Protocol, TypeVar

from contracts import DampingCommand, Event, ForceSample, HandCommand, JointSetpoint, LoopStats, Message, PlantState
from contracts.messages import HandTarget, StopRequest, SupervisorMode, TeachCommand
from leadthrough.gains import load_gains
from leadthrough.pendant.controls import HandReq, ReleaseReq, ReplayReq, Request, StopReq, SupervisorReq, TeachReq
from leadthrough.pendant.replay import REARM, START_LEAD, ReplayRun, load_taught, replay_trajectory
from services.common.deploy import LoadedDeploy
from services.common.robot import PlanarArm, fk2, jac2
from services.replay.core import Trajectory
from services.runtime.node import Node

M = TypeVar("M", bound=Message)
#: s: the most a stop's stamp is moved past the newest state (a stalled plant sends no states)
STOP_STAMP_MAX = 0.05
SNAPSHOT_PERIOD = 0.02  # s of wall time between snapshots (50 Hz: the page draws at >= 30 fps)
HAND_PERIOD = 0.02  # s of wall time between two hand targets published (<= 50 Hz)
STATS_LIVE = 3.0  # s of wall time: a service whose LoopStats are older is shown as not live
EVENTS_KEPT = 50
INBOX_BATCH = 2000  # inbox items routed at most per loop iteration


def _r(x: float, n: int = 5) -> float:
    return round(x, n) if math.isfinite(x) else 0.0


def workspace_config(deploy: LoadedDeploy, robot: Any) -> dict[str, Any]:
    """What the page draws the workspace from: link lengths [m], joint ranges and critical zones
    [rad], the kappa bands, the reduced-speed limit [m/s], the supervisors' maxima."""
    gains = load_gains(deploy.gains_path)
    low, high = gains.supervisor.kappa_bands()
    l1, l2 = robot.links[0].length, robot.links[1].length
    return {
        "robot": robot.name,
        "links": [l1, l2],
        "ranges": [[math.radians(a) for a in j.range_deg] for j in robot.joints],
        "critical": [[math.radians(a) for a in j.critical_deg] for j in robot.joints],
        "kappa_bands": [low, high],
        "kappa_min": gains.impedance.safety.kappa_min,
        "max_speed": gains.impedance.max_speed,
        "b_c_max": gains.supervisor.singularity.compile().max_output,
        "b_j_max": [rb.compile().max_output for rb in gains.supervisor.joints],
        "plant": deploy.deploy.plant,
        "mode": deploy.deploy.mode,
        # the elbow angle [rad] at each band: the singular zone is a ring around the stretched arm
        "elbow_at_band": [PlanarArm(robot).q2_at_kappa(k) for k in (low, high)],
    }


def _plant_time(st: PlantState | None, node: Node) -> float:
    """The plant time [s] a control message is stamped with: the newest plant state's (not the
    node's clock, which setpoints and hand commands, dated one chain period ahead, advance)."""
    return st.time if st is not None else max(node.clock(), 0.0)


def _pump(node: Node) -> None:
    """Route everything that came (up to :data:`INBOX_BATCH`), waiting at most 4 ms for the first:
    the loop then acts once, on the newest of each input (a turn per message would fall behind
    the ~1000 messages/s that come)."""
    if node.pump(0.004):
        for _ in range(INBOX_BATCH):
            if not node.pump(0.0):
                break


class _Raw(Protocol):
    """A raw input (:meth:`Node.raw_input`): (key, payload) pairs in arrival order."""

    items: collections.deque[tuple[str, bytes]]


def _with_senders(node: Node, raw: _Raw, model: type[M]) -> Iterator[tuple[str, M]]:
    """Take ``raw``'s payloads one by one: (sender, message) of each valid one whose key names its
    sender (the key it came on says who sent it, not a field)."""
    while raw.items:
        key, payload = raw.items.popleft()
        sender = node.keys.sender_of(key)
        msg = node.decode_as(model, key, payload) if sender is not None else None
        if sender is not None and msg is not None:
            yield sender, msg


class Newest(Generic[M]):
    """The newest message of a chain-rate input, validated only when it is wanted.

    The page needs about 50 states a second, the chain sends 200 of each input: the payloads
    are kept raw (:meth:`Node.raw_input`, bounded by the node's inbox) and only the newest is
    decoded — and so validated, an invalid one dropped, counted and reported like anywhere —
    when :meth:`get` asks for it, at most once per arrival.
    """

    def __init__(self, node: Node, pattern: str, model: type[M]) -> None:
        self.node = node
        self.raw = node.raw_input(pattern)
        self.model = model
        self.value: M | None = None
        self.wall = 0.0  # monotonic time [s] the newest arrival was taken from the inbox
        self._pending: tuple[str, bytes] | None = None

    def drain(self) -> list[tuple[str, bytes]]:
        """Take what arrived since the last call (the newest is kept for :meth:`get`)."""
        items = list(self.raw.items)
        self.raw.items.clear()
        if items:
            self._pending = items[-1]
            self.wall = time.monotonic()
        return items

    def get(self) -> M | None:
        """The newest valid message (decoding the newest arrival if not done yet)."""
        if self._pending is not None:
            key, payload = self._pending
            self._pending = None
            msg = self.node.decode_as(self.model, key, payload)
            if msg is not None and (self.value is None or msg.seq >= self.value.seq):
                self.value = msg
        return self.value


_REPLAY_MODES = (b'"mode":"replay"', b'"mode":"hold"')


@dataclass
class Teaching:
    """The taught-path recording the pendant asked for, and the paths the recorder reported."""

    active: str = ""  # name of the open recording ('' : none)
    paths: dict[str, str] = field(default_factory=dict)  # name -> file, from the recorder's Events


class _Inputs:
    """What the pendant reads from the bus, and what its loop keeps between two turns."""

    def __init__(self, node: Node) -> None:
        self.state = Newest(node, "plant/state/chain", PlantState)
        self.damping = Newest(node, "supervisor/damping", DampingCommand)
        self.force = Newest(node, "sensor/force", ForceSample)
        self.setpoint = Newest(node, "setpoint", JointSetpoint)
        self.hand = Newest(node, "operator/hand", HandCommand)
        self.replay_sp: JointSetpoint | None = None  # the newest setpoint of a replay (its payloads are looked at)
        self.events = node.raw_input("events/*")  # raw: the sender is the key each came on, not a field
        self.stats = node.raw_input("stats/*")
        self.ev_log: collections.deque[dict[str, Any]] = collections.deque(maxlen=EVENTS_KEPT)
        self.health: dict[str, tuple[float, LoopStats]] = {}  # service -> (wall time [s], its newest LoopStats)
        self.ev_id = 0
        self.pending_hand: HandReq | None = None  # the newest hand target not sent yet
        self.hand_wall = 0.0  # wall time [s] the last hand target went out
        self.snap_wall = 0.0  # wall time [s] of the last snapshot

    def drain_chain(self, node: Node) -> None:
        """Take the chain-rate inputs that came; decode only a replay's setpoints (the others when shown)."""
        node.cycles += len(self.state.drain())
        for inp in (self.damping, self.force, self.hand):
            inp.drain()
        for key, payload in self.setpoint.drain():
            if any(m in payload for m in _REPLAY_MODES):
                got = node.decode_as(JointSetpoint, key, payload)
                self.replay_sp = got if got is not None and got.mode in ("replay", "hold") else self.replay_sp

    def drain_stats(self, node: Node, now: float) -> None:
        """Keep each sender's newest valid LoopStats, with the wall time ``now`` [s] it came."""
        for sender, s in _with_senders(node, self.stats, LoopStats):
            self.health[sender] = (now, s)

    def shown_setpoint(self, every: int) -> JointSetpoint | None:
        """The setpoint to show: a replay's while it drives (the position controller takes it;
        ``every``: plant cycles per chain tick), else the newest."""
        sp = self.setpoint.get()
        if self.replay_sp is not None and sp is not None and self.replay_sp.seq >= sp.seq - 2 * every:
            return self.replay_sp
        return sp


class PendantBus:
    """The pendant's Zenoh client; run :meth:`run` in the main thread."""

    def __init__(self, deploy: LoadedDeploy, host: str, work: Path, taught: Path) -> None:
        self.deploy = deploy
        self.host = host
        self.work = work
        self.taught_dir = taught.resolve()  # the recorder's folder of taught paths: replay only what is in it
        self.board = deploy.deploy.plant == "board"
        self.notes: queue.SimpleQueue[tuple[str, str]] = queue.SimpleQueue()  # (kind, detail) from the server
        self.access_refusals = 0  # requests and sign-ins the server refused (for want of a session or role)
        self.requests: queue.SimpleQueue[tuple[Request, float]] = queue.SimpleQueue()  # and when it came [s]
        self.snapshot: dict[str, Any] = {"t": None, "connected": False}
        self.config: dict[str, Any] = {}
        self.running = True
        self.refused = 0  # requests refused by the rules of the controls (not by validation)
        self.teaching = Teaching()
        self.replay: ReplayRun | None = None
        self.replay_note = ""
        self.clients = 0  # websocket connections (the server counts them)
        self._taught: dict[str, Trajectory] = {}  # name -> taught path, read ahead
        self._rearm_wall: float | None = None  # a replay ended while its button was held: wall time of the last request
        self._seq = 0

    def submit(self, req: Request) -> None:
        """Hand a validated request to the bus loop (thread-safe)."""
        self.requests.put((req, time.monotonic()))

    def access_refused(self, detail: str) -> None:
        """Report a refusal of the server's (no session, a role short, a wrong sign-in) as an
        Event of kind ``access_refused`` (thread-safe; a flood is counted, not all published)."""
        self.access_refusals += 1
        self.notes.put(("access_refused", detail[:900]))

    def note(self, detail: str) -> None:
        """A line for the log (thread-safe): who signed in."""
        self.notes.put(("log", detail[:900]))

    def plant_refusal(self, req: Request) -> str | None:
        """Why the plant this pendant serves does not take ``req``, or None.

        On a board plant the page cannot see the cell: it has no enabling device of its own
        that the board reads, so nothing that moves the arm is taken from it (mouse guiding has
        no simulated operator to drive there, and a replay is run at the cell)."""
        if self.board and isinstance(req, (HandReq, ReplayReq)):
            return f"{req.type} from the pendant needs a simulated plant: this is a real robot (plant: board)"
        return None

    # ------------------------------------------------------------------ the loop
    def run(self) -> None:
        """Join the bus and serve until :attr:`running` is cleared or the node is shut down."""
        with Node("pendant", self.deploy, self.host) as node:
            self.node = node
            self.config = workspace_config(self.deploy, node.robot)
            self._serve(node)

    def _serve(self, node: Node) -> None:
        links = (node.robot.links[0].length, node.robot.links[1].length)
        every = node.deploy.deploy.rates.chain_every
        inp = _Inputs(node)
        node.event("started", detail="teach pendant")
        while node.running and self.running:
            _pump(node)
            now = time.monotonic()
            inp.drain_chain(node)
            self._take_events(node, inp)
            inp.drain_stats(node, now)
            self._drain_notes(node)
            self._take_requests(node, inp)
            self._send_hand(node, inp, now)
            self._poll_replay(node, inp.state.value, inp.replay_sp, now)
            node.maybe_publish_stats()
            if now - inp.snap_wall >= SNAPSHOT_PERIOD:
                inp.snap_wall = now
                self.snapshot = self._snapshot(inp, every, now, links)
        if self.replay is not None:
            self.replay.stop()
        node.event("stopped", detail="teach pendant")

    def _take_events(self, node: Node, inp: _Inputs) -> None:
        """Log each valid Event that came (for the page) and take the taught paths from them."""
        for sender, e in _with_senders(node, inp.events, Event):
            inp.ev_id += 1
            inp.ev_log.append(self._event_row(inp.ev_id, sender, e))
            self._note_event(sender, e)

    def _take_requests(self, node: Node, inp: _Inputs) -> None:
        """Act on the server's requests: a stop at once, a hand target kept for :meth:`_send_hand`."""
        while True:
            try:
                req, came = self.requests.get_nowait()
            except queue.Empty:
                return
            if isinstance(req, HandReq):
                inp.pending_hand = req  # the newest target wins; sent at most every HAND_PERIOD
            elif isinstance(req, StopReq):
                self._stop(node, inp.state.get(), max(0.0, came - inp.state.wall))
            else:
                self._act(node, req, inp.state.get())

    def _send_hand(self, node: Node, inp: _Inputs, now: float) -> None:
        """Publish the newest hand target, at most every :data:`HAND_PERIOD` of wall time."""
        hand = inp.pending_hand
        if hand is None or now - inp.hand_wall < HAND_PERIOD:
            return
        target = HandTarget(
            seq=self._next_seq(), time=_plant_time(inp.state.value, node), target=(hand.x, hand.y), engaged=hand.engaged
        )
        self._publish(node, "pendant/hand", target)
        inp.pending_hand, inp.hand_wall = None, now

    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def _publish(self, node: Node, key: str, msg: Any) -> None:
        node.publish(key, msg)

    # ------------------------------------------------------------------ requests
    def _stop(self, node: Node, st: PlantState | None, after: float) -> None:
        """Publish the stop, stamped with the plant time of the press: the newest state's time plus
        the wall time [s] from taking it to the press (``after``, at most :data:`STOP_STAMP_MAX`),
        so a pendant that lags behind the states does not date the press too early (in lockstep
        plant time runs at the real-time factor, close to 1, so the wall time stands in for plant
        time)."""
        t = _plant_time(st, node) + (min(after, STOP_STAMP_MAX) if st is not None else 0.0)
        for _ in range(3):  # one is enough on a reliable link; three cost nothing
            self._publish(node, "pendant/stop", StopRequest(seq=self._next_seq(), time=t, reason="pendant"))
        if self.replay is not None:
            self._end_replay("stop button")
        node.log(f"stop button at plant time {t:.3f} s ({after * 1e3:.1f} ms after the newest state came)")

    def _act(self, node: Node, req: Request, st: PlantState | None) -> None:
        """Act on a request other than a stop (:meth:`_stop`) or a hand target (sent by the loop)."""
        t = _plant_time(st, node)
        if isinstance(req, TeachReq):
            cmd = TeachCommand(seq=self._next_seq(), time=t, action=req.action, name=req.name)
            self._publish(node, "pendant/teach", cmd)  # the recorder's Events say when it started and finished
        elif isinstance(req, SupervisorReq):
            self._publish(node, "pendant/supervisor", SupervisorMode(seq=self._next_seq(), time=t, supervised=req.on))
        elif isinstance(req, ReleaseReq):
            self._rearm_wall = None
            if self.replay is not None:
                self._end_replay("replay button released")
                self._rearm_wall = None
        elif isinstance(req, ReplayReq):
            self._replay_request(node, req, st)

    def _replay_request(self, node: Node, req: ReplayReq, st: PlantState | None) -> None:
        now = time.monotonic()
        if self.replay is not None:
            if self.replay.name == req.name:
                self.replay.held_t = st.time if st is not None else self.replay.held_t  # hold-to-run: still held
            return
        if self._rearm_wall is not None and now - self._rearm_wall < REARM:
            self._rearm_wall = now  # still the same press: one replay per press
            return
        self._rearm_wall = None
        path = self.teaching.paths.get(req.name)
        if path is None:
            self._refuse(f"no taught path {req.name!r}")
            return
        if st is None or st.status.estop or st.status.enabling:
            self._refuse("replay needs a live plant, not stopped, with nobody guiding")
            return
        if self.taught_file(f"taught path {path}") is None:  # checked again: the file may have changed
            return
        try:
            taught = self._taught.get(req.name) or load_taught(Path(path))
            traj = replay_trajectory(taught, (st.q[0], st.q[1]), st.time, req.speed)
        except (ValueError, OSError) as exc:
            self._refuse(f"cannot replay {req.name}: {exc}")
            return
        self.work.mkdir(parents=True, exist_ok=True)
        self.replay = ReplayRun.start(
            self.deploy.path, self.host, req.name, traj, req.speed, self.work, self.work / "replay.log", st.time
        )
        self.replay_note = f"replaying {req.name} at {req.speed:g}x"
        node.log(f"{self.replay_note} (pid {self.replay.proc.pid}, moves at plant time {traj.t0:.2f} s)")

    def _poll_replay(self, node: Node, st: PlantState | None, sp: JointSetpoint | None, now: float) -> None:
        run = self.replay
        if run is None or st is None:
            return
        if sp is not None and sp.mode in ("replay", "hold") and sp.source_time >= run.trajectory.t0 - START_LEAD:
            run.joined = True
        why = run.due_to_end(st.time, now)
        if why:
            self._end_replay(why)

    def _end_replay(self, why: str) -> None:
        run = self.replay
        if run is None:
            return
        run.stop()
        self.replay = None
        self.replay_note = f"replay of {run.name} ended: {why}"
        self._rearm_wall = time.monotonic()  # the button must be let go before the next replay
        print(f"[pendant] {self.replay_note}", file=sys.stderr, flush=True)

    def _refuse(self, why: str) -> None:
        self.refused += 1
        self.replay_note = why
        print(f"[pendant] refused: {why}", file=sys.stderr, flush=True)

    # ------------------------------------------------------------------ what came in
    def _drain_notes(self, node: Node) -> None:
        """Publish what the server reported (refusals as Events, the first ones and then every
        hundredth: a flood is counted in :attr:`access_refusals`, not amplified)."""
        while True:
            try:
                kind, detail = self.notes.get_nowait()
            except queue.Empty:
                return
            if kind == "log":
                node.log(detail)
                continue
            n = self.access_refusals
            if n <= 20 or n % 100 == 0:
                node.log(f"refused: {detail} ({n} refused)")
                node.event("access_refused", detail=f"{detail} ({n} refused)")

    def taught_file(self, detail: str) -> Path | None:
        """The taught path an Event's ``detail`` names (``taught path FILE``), if it is an MCAP
        file inside :attr:`taught_dir` once every link is resolved; else None (and said)."""
        if not detail.startswith("taught path "):
            return None
        raw = Path(detail[len("taught path ") :])
        p = raw.resolve()
        if p.suffix != ".mcap" or not p.is_relative_to(self.taught_dir) or p.parent != self.taught_dir:
            self._refuse(f"taught path {str(raw)[:200]!r} is outside {self.taught_dir}: not offered")
            return None
        return p

    def _note_event(self, sender: str, e: Event) -> None:
        """Taught paths as the recorder reports them (``taught path FILE``), taken only from
        the recorder's own key and only inside :attr:`taught_dir`."""
        if sender == "recorder" and (p := self.taught_file(e.detail)) is not None:
            if e.kind == "started":
                self.teaching.active = p.stem
            elif e.kind == "stopped":
                self.teaching.paths[p.stem] = str(p)
                self.teaching.active = ""
                # read the taught path ahead, off the bus loop (a recording takes a second to read)
                threading.Thread(target=self._preload, args=(p.stem, p), daemon=True).start()

    def _preload(self, name: str, path: Path) -> None:
        try:
            self._taught[name] = load_taught(path)
        except (ValueError, OSError) as exc:
            print(f"[pendant] taught path {path}: {exc}", file=sys.stderr, flush=True)

    @staticmethod
    def _event_row(i: int, sender: str, e: Event) -> dict[str, Any]:
        return {
            "id": i,
            "t": _r(e.time, 3),
            "service": sender,
            "kind": e.kind,
            "zone": e.zone,
            "value": None if e.value is None else _r(e.value, 4),
            "detail": e.detail[:200],
        }

    def _snapshot(self, inp: _Inputs, every: int, now: float, links: tuple[float, float]) -> dict[str, Any]:
        """What the page shows (a new dict: the server's thread reads it unlocked); ``every``: plant
        cycles per chain tick, ``now``: wall time [s], ``links``: the arm's link lengths [m]."""
        st, sp = inp.state.get(), inp.shown_setpoint(every)
        out: dict[str, Any] = {"connected": st is not None, "wall": round(time.time(), 3)}
        if st is not None:
            out.update(_plant_fields(st, links))
        out.update(_command_fields(inp.damping.get(), inp.force.get(), sp, inp.hand.get()))
        out["health"] = [_health_row(name, *inp.health[name], now) for name in sorted(inp.health)]
        imp = inp.health.get("impedance")
        out["supervised"] = None if imp is None else bool(imp[1].extra.get("supervised", 1.0))
        out["events"] = list(inp.ev_log)[-20:]
        run = self.replay
        out["replay"] = {
            "active": run is not None,
            "name": run.name if run else "",
            "progress": run.progress(st.time) if run and st else 0.0,
            "joined": bool(run and run.joined),
            "note": self.replay_note,
        }
        out["teaching"] = {"active": self.teaching.active, "paths": sorted(self.teaching.paths)}
        out["clients"] = self.clients
        out["refused"] = self.refused
        out["access_refused"] = self.access_refusals
        return out


def _plant_fields(st: PlantState, links: tuple[float, float]) -> dict[str, Any]:
    """The snapshot's view of plant state ``st``: joints [rad, rad/s], elbow and tool [m], tool
    speed [m/s], status, actuation and the simulated contact force [N]."""
    l1, l2 = links
    q1, q2 = st.q[0], st.q[1]
    j11, j12, j21, j22 = jac2(q1, q2, l1, l2)
    v = (j11 * st.qd[0] + j12 * st.qd[1], j21 * st.qd[0] + j22 * st.qd[1])
    elbow = (l1 * math.cos(q1), l1 * math.sin(q1))
    ee = fk2(q1, q2, l1, l2)
    return {
        "t": _r(st.time, 4),
        "seq": st.seq,
        "source": st.source,
        "q": [_r(q1), _r(q2)],
        "qd": [_r(st.qd[0]), _r(st.qd[1])],
        "elbow": [_r(elbow[0]), _r(elbow[1])],
        "ee": [_r(ee[0]), _r(ee[1])],
        "tool_speed": _r(math.hypot(*v)),
        "status": st.status.model_dump(),
        "applied": {"enable": st.applied.enable, "brake": st.applied.brake, "holding": st.applied.holding},
        "contact_force": None if st.truth is None else [_r(x, 3) for x in st.truth.contact_force],
    }


def _command_fields(
    dc: DampingCommand | None, fs: ForceSample | None, sp: JointSetpoint | None, hc: HandCommand | None
) -> dict[str, Any]:
    """The snapshot's view of the damping, force, setpoint and hand that came (absent: left out)."""
    out: dict[str, Any] = {}
    if dc is not None:
        out["damping"] = {
            "kappa": _r(dc.kappa),
            "b_c": _r(dc.b_c, 3),
            "b_j": [_r(b, 4) for b in dc.b_j],
            "singular_zone": dc.singular_zone,
            "joint_zones": list(dc.joint_zones),
        }
    if fs is not None:
        out["force"] = {"f": [_r(x, 3) for x in fs.force], "valid": fs.valid, "taring": fs.taring}
    if sp is not None:
        out["setpoint"] = {"mode": sp.mode, "q_des": [_r(x) for x in sp.q_des]}
    if hc is not None:
        out["hand"] = {"anchor": [_r(x) for x in hc.anchor], "engaged": hc.engaged}
    return out


def _health_row(name: str, wall: float, s: LoopStats, now: float) -> dict[str, Any]:
    """Service ``name``'s row of the health table: its LoopStats ``s``, come at wall time ``wall`` [s]."""
    # the loop's own inputs (events and stats are sporadic and say nothing of a loop's lag)
    ages = [i.age_ms[1] for k, i in s.inputs.items() if not k.startswith(("events/", "stats/"))]
    return {
        "service": name,
        "live": now - wall < STATS_LIVE,
        "seen_s": round(now - wall, 1),
        "rate_hz": round(s.rate_hz, 1),
        "cpu": round(s.cpu_percent, 1),
        "input_age_p99_ms": round(max(ages), 2) if ages else None,
        "stale": sum(i.stale for i in s.inputs.values()),
        "dropped": s.dropped,
        "extra": {k: round(v, 3) for k, v in s.extra.items()},
    }
