"""Plant node: the clock of the loop.

Each cycle k it publishes PlantState k — on ``plant/state/chain`` at the hand chain's ticks,
on ``plant/state/servo`` otherwise — takes MotorCommand k, then steps the plant by one period.
With ``servo: in_plant`` the position controller runs here (a :class:`ServoController` the
runtime passes in): the plant calls it with state k instead of publishing the servo states
and waiting for the command from the bus.
With the FMU plant (or the board emulator) the simulated operator's hand comes at the chain's
rate: each HandCommand says where the hand is at its time, and between two the plant moves
the anchor along the hand's velocity. The state echoes what the plant applied (``applied``).

* ``lockstep``: waits for command k and the hand command due at cycle k (up to
  ``timeouts.lockstep_wait`` of wall time). A run is deterministic and goes as fast as the
  servo loop answers. When a wait times out the plant goes
  on at wall-clock pace, applying the command watchdog, until commands return.
* ``realtime``: steps on a wall-clock schedule at the plant rate; whatever arrived by the
  deadline is applied and a late command k counts as a deadline miss; a cycle that starts
  more than one period late resynchronises the schedule (an overrun) instead of bursting.

In both modes the watchdog turns the motors off and engages the brake once the newest
command is older than ``timeouts.command_stale`` of plant time, and the hand lets go once the
newest hand command is older than ``timeouts.hand_stale``. A StopRequest (the pendant's stop
button) latches torque off and brake on at the next cycle, until the plant restarts
(``status.estop`` says so in every state from then on).
"""

from __future__ import annotations

import array
import importlib
import itertools
import json
import time
from collections.abc import Callable
from pathlib import Path

from contracts import Applied, HandCommand, MotorCommand, PlantState, PlantStatus, PlantTrace, PlantTruth, built
from contracts.graph import SERVICES
from services.common.config import ConfigError
from services.common.limits import SafetySectionView, ServoGainsView, limits_for
from services.common.robot import START_POSE
from services.plant.interface import HandInput, Plant, PlantReading, ServoController
from services.plant.safety import SafetyMonitor
from services.plant.watchdog import Actuation, CommandWatchdog
from services.runtime import shutdown
from services.runtime.inputs import Input
from services.runtime.liveliness import wait_alive
from services.runtime.node import Node
from services.runtime.options import ServiceOptions
from services.runtime.plausible import EPOCH_AHEAD

STARTUP_TIMEOUT = 60.0  # s to wait for the other services' liveliness tokens
GUARD = 0.0002  # s before a realtime deadline reserved for stepping the plant
STAMPS = 100_000  # cycles whose publish times the period jitter figure is taken over (100 s at 1 kHz)
#: s of plant time a stopped plant (a signal, not the run's end) runs braked, torque off, before
#: it lets go of the arm: the recording ends with the arm braked, whatever was stopped before it
BRAKE_OUT = 0.05


def make_plant(node: Node, opts: ServiceOptions) -> Plant:
    """The plant the deploy file names."""
    d = node.deploy.deploy
    dt = 1.0 / d.rates.plant
    if d.plant == "fmu":
        from services.plant.fmu import FmuPlant

        return FmuPlant(node.robot, dt, seed=opts.seed, q0=opts.q0 or START_POSE)
    try:
        board = importlib.import_module("services.plant.board")  # the board gateway
    except ImportError as exc:
        raise ConfigError(f"{node.deploy.path}: plant: 'board' gateway is not available: {exc}") from exc
    plant: Plant = board.BoardPlant(node.deploy, node.robot, dt, node.event, node.log)
    return plant


def draw_epoch(state_dir: Path, robot: str) -> int:
    """A new run's epoch: microseconds since 1970, and above the last one this state folder
    saw (a clock stepped back must not make a restarted plant's run look older). A
    :class:`ConfigError` if that is more than EPOCH_AHEAD ahead of the wall clock: every node
    would refuse the run as implausible until the clock caught up, so the plant does not start."""
    path = state_dir / f"{robot}-epoch.json"
    try:
        last = int(json.loads(path.read_text())["epoch"])
    except (OSError, ValueError, KeyError, TypeError):
        last = 0
    now = time.time_ns() // 1000
    epoch = max(now, last + 1)
    if not 0 < epoch < 2**53:
        raise ConfigError(f"{path}: last epoch {last} is out of range; delete the file")
    if epoch > now + EPOCH_AHEAD:  # every node would refuse it until the clock caught up: fail safe, say why
        raise ConfigError(
            f"the host's clock is {(epoch - now) / 1e6:.1f} s behind the last run's epoch (in {path}), the "
            f"services would refuse the new run as implausible: set the clock (NTP), or delete {path} and "
            "restart every service"
        )
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"epoch": epoch}))
    except OSError:
        pass  # the epoch is still new by the wall clock
    return epoch


def make_monitor(node: Node, opts: ServiceOptions) -> SafetyMonitor | None:
    """The safety monitor for this run, or None where it is off: the simulated baseline, the
    gains file's ``impedance.safety.enabled: false`` on the simulated plant, or a baseline with
    ``unsafe_baseline`` on a board plant (which says so)."""
    d = node.deploy.deploy
    safety = node.gains("impedance", SafetySectionView).safety
    if not d.keeps_layer(opts.supervisor):
        if d.plant == "board":
            node.log("WARNING: unsafe_baseline: the hard layer and the safety monitor are OFF on a real robot")
        return None
    if not safety.enabled:  # the gains file's switch: honoured on the simulated plant only
        if d.plant == "fmu":
            node.log("impedance.safety.enabled is false: the safety monitor is off (simulated plant)")
            return None
        node.log("warning: impedance.safety.enabled is false: ignored on a real robot (unsafe_baseline: false)")
    limits = limits_for(node.robot, node.gains("position", ServoGainsView).joints, d.rates.plant, safety)
    return SafetyMonitor.for_robot(limits, node.robot)


def serve(
    node: Node, opts: ServiceOptions, servo: Callable[[Node, ServiceOptions], ServoController] | None = None
) -> None:
    """Run the clock until the duration is reached or shut down. ``servo``: makes the position
    controller this process runs beside the plant (``servo: in_plant``; the runtime passes it),
    else the commands come from the bus (``position/command``)."""
    d = node.deploy.deploy
    node.own_epoch(draw_epoch(Path(opts.state_dir), node.robot.name))
    plant = make_plant(node, opts)
    try:
        placed = {s for h in d.hosts for s in d.processes_on(h)}  # with servo: in_plant, not position
        hand_expected = plant.needs_hand and "operator" in placed
        local = servo(node, opts) if servo is not None else None
        commands = node.input("position/command", keep=8) if local is None else None
        hands = node.input("operator/hand", keep=8) if hand_expected else None
        others = [s for s in SERVICES if s != "plant" and (s in placed or s in opts.expect)]
        if not hand_expected:
            others = [s for s in others if s != "operator"]
        if local is not None:
            node.log("the position controller runs in this process (servo: in_plant)")
        monitor = make_monitor(node, opts)  # while the others start
        missing = wait_alive(node, others, STARTUP_TIMEOUT)
        if missing:
            node.log(f"starting without {', '.join(missing)} (no liveliness token after {STARTUP_TIMEOUT:.0f} s)")
        PlantLoop(node, plant, opts, commands, hands, local, monitor).run()
    finally:
        with shutdown.deferred():  # motors off and the board told so, whatever signal comes next
            plant.close()


def _hand_due(hands: Input[HandCommand], t: float) -> HandCommand | None:
    """The newest hand command whose time has come at plant time ``t`` [s]: the newest one as a
    rule (``Input.newest_due`` looks through all it keeps only while that one is still ahead)."""
    h = hands.newest
    if h is not None and h.time <= t + 1e-9:
        return h
    return hands.newest_due(t)


def _hand_at(h: HandCommand | None, t: float, stale_after: float) -> HandInput | None:
    """The hand at plant time ``t`` [s] from the newest hand command (None: let go)."""
    if h is None or t - h.time > stale_after:
        return None
    lead = t - h.time
    a, v = h.anchor, h.anchor_velocity
    return HandInput((a[0] + v[0] * lead, a[1] + v[1] * lead), v, h.engaged)


#: PlantStatus fields in the order of :meth:`PlantLoop._status_of`'s key
_STATUS_FIELDS = (
    "enabled",
    "brake",
    "estop",
    "watchdog",
    "fault",
    "end_stop",
    "enabling",
    "safety_stop",
    "deadline_misses",
    "command_timeouts",
)


def _period_jitter(stamps: array.array[float], n: int) -> str:
    """The cycle period's p50, p99 and maximum over the ring ``stamps`` of publish times [s]
    after ``n`` publishes (the newest :data:`STAMPS` of them)."""
    first = n % STAMPS if n > STAMPS else 0
    ordered = stamps[first:] + stamps[:first] if n > STAMPS else stamps[:n]
    periods = sorted(b - a for a, b in itertools.pairwise(ordered)) or [0.0]
    p50, p99 = periods[len(periods) // 2], periods[int(0.99 * len(periods))]
    return f"cycle period p50 {p50 * 1e6:.0f} us, p99 {p99 * 1e6:.0f} us, max {periods[-1] * 1e6:.0f} us"


class PlantLoop:
    """The plant's clock. Each cycle reads as ros2_control's does: :meth:`read` (state k out,
    command k and the hand due now in), :meth:`update` (what the motors get), :meth:`write`
    (step the plant with it), :meth:`pace` (the wall-clock schedule).

    ``commands``: the position service's commands from the bus (None when ``local``, the
    position controller in this process, answers each state); ``hands``: the simulated
    operator's hand commands (None: no hand); ``monitor``: the safety monitor (None: off).
    """

    def __init__(
        self,
        node: Node,
        plant: Plant,
        opts: ServiceOptions,
        commands: Input[MotorCommand] | None,
        hands: Input[HandCommand] | None,
        local: ServoController | None = None,
        monitor: SafetyMonitor | None = None,
    ) -> None:
        d = node.deploy.deploy
        self.node, self.plant, self.local, self.monitor = node, plant, local, monitor
        self.commands, self.hands = commands, hands
        self.stops = node.input("pendant/stop", keep=2)  # any valid stop request brakes: it only makes things safer
        self.dt = 1.0 / d.rates.plant  # s
        self.every = d.rates.chain_every
        self.lockstep = not node.realtime
        self.lockstep_wait = d.timeouts.lockstep_wait  # s of wall time
        self.wd = CommandWatchdog(node.dof, d.timeouts.command_stale)
        self.hand_stale = d.timeouts.hand_stale  # s of plant time
        if monitor is not None:  # in every LoopStats; it changes only with a safety stop's Event
            node.extra["safety_stops"] = float(monitor.stops)
        self.n_end = round(opts.duration / self.dt) if opts.duration > 0 else None  # the last cycle
        self.misses = self.timeouts = self.overruns = 0
        self.degraded = False  # lockstep after a timed-out wait: pace on the wall clock until commands return
        self.hand_absent = False  # lockstep after a timed-out wait for a hand: do not wait for hands
        self.stale = False  # the motor commands are stale: the watchdog holds torque off, brake on
        self.reading = plant.reading()  # state `seq`
        self.seq = 0
        self.due = -1  # the chain tick whose hand command is due at cycle `seq`
        self.mine: MotorCommand | None = None  # the command `local` gave for state `seq`
        self.have_command = False  # command `seq` came (by the deadline)
        self.last: MotorCommand | None = None  # the newest command the watchdog accepted
        self.applied = Applied(torque=[0.0] * node.dof)  # what the plant applied before state `seq`
        self.trace: list[PlantState] = []  # this chain period's states, for the recorder
        self.start = self.tick = 0.0  # wall time [s] of the run's start and of cycle `seq`'s schedule
        # wall time of each state publish, for the period jitter figure: a ring of the last
        # STAMPS, allocated here at its full size, so the process does not grow while it fills
        self.stamps = array.array("d", bytes(8 * STAMPS))
        self.n_stamps = 0
        # the status changes a few times a run, the state every cycle, and a built message is
        # never changed in place: the states of unchanged cycles share one PlantStatus
        self._status_key: tuple[bool | int, ...] = ()
        self._status: PlantStatus | None = None

    def run(self) -> None:
        """Cycle until the duration is reached or the node stops, then brake out and report."""
        node, d = self.node, self.node.deploy.deploy
        self.start = self.tick = time.monotonic()
        node.settle()  # start-up is over: no full garbage collection of it inside the loop
        detail = f"{self.plant.source} plant, {d.mode}, {d.rates.plant:g} Hz, chain {d.rates.chain:g} Hz"
        node.event("started", t=self.reading.t, detail=detail)
        n_end = self.n_end
        while node.running and (n_end is None or self.seq <= n_end) and self.cycle():
            pass
        if not node.running:  # stopped by a signal mid-run: brake the arm, and record it, before letting go
            with shutdown.deferred():
                self.brake_out()
        self._report()

    def cycle(self) -> bool:
        """One cycle: read, update, write, pace. False once the run's last state is out."""
        if not self.read():
            return False
        act, hand = self.update()
        self.write(act, hand)
        self.pace()
        return True

    # ------------------------------------------------------------------ read
    def read(self) -> bool:
        """Publish state k (the in-plant servo answers it here), then collect command k and the
        hand command due now. False after the run's last state (nothing to collect)."""
        self.mine = self._publish()
        if self.n_end is not None and self.seq == self.n_end:
            return False
        self.have_command = self._collect()
        return True

    def _publish(self) -> MotorCommand | None:
        """State ``seq`` on the bus (the chain's ticks to the chain, the rest to a position
        service on the bus), to the in-plant servo, and at a chain period's end the period's
        trace; returns the in-plant servo's command (None: it comes from the bus)."""
        node, seq, every, local = self.node, self.seq, self.every, self.local
        now = time.monotonic()
        self.stamps[self.n_stamps % STAMPS] = now
        self.n_stamps += 1
        node.run.tick(seq, self.reading.t, now)
        held = self.monitor is not None and self.monitor.stopped
        state = self._state(self.applied, self.wd.stopped, held)
        self.trace.append(state)
        if seq % every == 0:
            node.publish("plant/state/chain", state)
        elif local is None:  # the servo states are for the position service only
            node.publish("plant/state/servo", state)
        mine: MotorCommand | None = None
        if local is not None:  # the position controller, here: what came meanwhile first (setpoints, hands)
            node.route_pending()
            mine = local.step(state)  # in lockstep it waits for its setpoint
        if seq % every == every - 1 or (self.n_end is not None and seq == self.n_end):
            self._flush_trace()
        return mine

    def _collect(self) -> bool:
        """Wait for command ``seq`` and the hand command due now (lockstep: up to the lockstep
        wait, or one period while degraded; realtime: until the deadline), then hand every
        command that came to the watchdog. Whether command ``seq`` came."""
        seq, every = self.seq, self.every
        self.due = (seq // every - 1) * every
        if self.lockstep:
            deadline = time.monotonic() + (self.dt if self.degraded else self.lockstep_wait)
        else:
            deadline = self.tick + self.dt - GUARD
        # the usual realtime cycle has both (the command from the controller here): no wait
        have_command = self._has_command()
        if not (have_command and self._has_hand()):
            self.node.wait(self._ready, max(0.0, deadline - time.monotonic()))
            have_command = self._has_command()  # nothing is routed to the inputs after this wait
        wd, t, mine = self.wd, self.reading.t, self.mine
        if mine is not None and wd.accept(seq, t, tuple(mine.torque), mine.enable, mine.brake):
            self.last = mine
        for s, c in self.commands.items() if self.commands is not None else ():
            # a command answers one of this plant's states: its time is that state's, not its claim
            t_s = t - (seq - s) * self.dt
            if s <= seq and wd.accept(s, t_s, tuple(c.torque), c.enable, c.brake):
                self.last = c
        return have_command

    def _has_command(self) -> bool:
        """Command ``seq`` is here (from the in-plant servo or the bus)."""
        return self.mine is not None or (self.commands is not None and self.commands.get(self.seq) is not None)

    def _has_hand(self) -> bool:
        """The hand command due now is here, or the cycle does not wait for it."""
        hands, due = self.hands, self.due
        return hands is None or due < 0 or not self.lockstep or self.hand_absent or hands.get(due) is not None

    def _ready(self) -> bool:
        return self._has_command() and self._has_hand()

    # ------------------------------------------------------------------ update
    def update(self) -> tuple[Actuation, HandInput | None]:
        """Count the cycle and what did not come, then decide what the motors get (the command
        watchdog, then the safety monitor, which only adds braking) and where the hand is."""
        node = self.node
        node.cycles += 1
        node.maybe_publish_stats()
        self._count_missing()
        act = self._decide()
        hands, t = self.hands, self.reading.t
        hand = _hand_at(_hand_due(hands, t), t, self.hand_stale) if hands else None
        if hands is not None and hand is None and hands.newest is not None:
            hands.stale += 1  # hand commands came, but none fresh: the hand lets go
        return act, hand

    def _count_missing(self) -> None:
        """Count a missing hand command and a missing motor command. Lockstep waits for a hand
        once, then goes on without one until they come again; a missing motor command is a
        timeout, and the loop paces on the wall clock until commands return. In realtime a
        missing motor command is a deadline miss."""
        node, seq, t, hands = self.node, self.seq, self.reading.t, self.hands
        if self.lockstep and hands is not None and self.due >= 0:
            got = hands.get(self.due) is not None
            if not got and not self.hand_absent:
                self.timeouts += 1
                node.event("watchdog", seq=seq, t=t, detail=f"no hand command for cycle {seq}: going on without")
            self.hand_absent = not got
        if not self.have_command:
            if self.lockstep:
                if not self.degraded:
                    self.timeouts += 1
                    node.event("watchdog", seq=seq, t=t, detail=f"no command for cycle {seq}: pacing on the wall clock")
                self.degraded = True
            else:
                self.misses += 1
        elif self.lockstep:
            self.degraded = False

    def _decide(self) -> Actuation:
        """The actuation for this cycle: a stop request latches torque off and brake on, the
        watchdog turns stale commands off, and the safety monitor judges the measured arm."""
        node, wd, r, seq = self.node, self.wd, self.reading, self.seq
        if self.stops.newest is not None and wd.stop():
            node.event("watchdog", seq=seq, t=r.t, detail="stop requested (pendant): torque off, brake on")
        act, stale = wd.decide(r.t)
        if stale != self.stale:
            what = "stale: torque off, brake on" if stale else "back: torque on"
            node.event("watchdog", seq=seq, t=r.t, detail=f"motor commands {what}")
            self.stale = stale
        monitor = self.monitor
        if monitor is None:
            return act
        power = not (stale or wd.stopped or r.estop or r.fault)
        verdict = monitor.step((r.q[0], r.q[1]), (r.qd[0], r.qd[1]), r.force_raw, r.enabling, act, power)
        if verdict.event:
            node.event("safety", seq=seq, t=r.t, detail=verdict.event, value=verdict.value)
            node.extra["safety_stops"] = float(monitor.stops)
        return verdict.act

    # ------------------------------------------------------------------ write, pace
    def write(self, act: Actuation, hand: HandInput | None) -> None:
        """Step the plant one period with ``act`` and ``hand``: state ``seq + 1``."""
        last, stale = self.last, self.stale
        self.applied = built(
            Applied,
            seq=-1 if stale else self.wd.last_seq,
            torque=list(act.torque),
            enable=act.enable,
            brake=act.brake,
            setpoint_age=None if stale or last is None else last.setpoint_age,
            holding=False if stale or last is None else last.holding,
        )
        self.reading = self.plant.step(act, hand)
        self.seq += 1

    def pace(self) -> None:
        """Realtime, or lockstep while degraded: sleep until the next cycle's start; a cycle
        more than a period behind resynchronises the schedule (an overrun) instead of bursting."""
        if self.lockstep and not self.degraded:
            return
        self.tick += self.dt
        wait = self.tick - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        elif wait < -self.dt:
            self.overruns += 1
            self.tick = time.monotonic()

    # ------------------------------------------------------------------ states, the run's end
    def _state(self, applied: Applied, stopped: bool, safety_stop: bool = False) -> PlantState:
        """State ``seq`` from the current reading, after ``applied``; ``stopped``: torque off by
        the watchdog's latch; ``safety_stop``: the safety monitor holds the arm."""
        # built, not validated: our own output, every cycle; every receiver validates it on decode
        r = self.reading
        truth = None
        if r.ee is not None and r.contact_force is not None and r.qd_true is not None:
            truth = built(PlantTruth, ee=r.ee, contact_force=r.contact_force, qd=list(r.qd_true))
        return built(
            PlantState,
            epoch=self.node.run.epoch,
            seq=self.seq,
            time=r.t,
            q=list(r.q),
            qd=list(r.qd),
            force_raw=r.force_raw,
            status=self._status_of(r, stopped, safety_stop),
            source=self.plant.source,
            applied=applied,
            truth=truth,
        )

    def _status_of(self, r: PlantReading, stopped: bool, safety_stop: bool) -> PlantStatus:
        """The PlantStatus of reading ``r``: the last one built while its fields are unchanged."""
        key = (
            r.enabled,
            r.brake,
            r.estop or stopped,
            r.watchdog,
            r.fault,
            r.end_stop,
            r.enabling,
            safety_stop,
            self.misses,
            self.timeouts,
        )
        if self._status is None or key != self._status_key:
            self._status = built(PlantStatus, **dict(zip(_STATUS_FIELDS, key, strict=True)))
            self._status_key = key
        return self._status

    def _flush_trace(self) -> None:
        """Publish the states since the last trace, up to state ``seq``, for the recorder."""
        trace, epoch = self.trace, self.node.run.epoch
        self.node.publish("plant/trace", PlantTrace(epoch=epoch, seq=self.seq, time=trace[-1].time, states=trace))
        self.trace = []

    def brake_out(self) -> None:
        """Run :data:`BRAKE_OUT` of plant time with the torque off and the brake on (at the
        plant's rate in realtime) from the cycle the loop stopped at, publishing the states and
        the trace."""
        node, plant, wd, dt, every = self.node, self.plant, self.wd, self.dt, self.every
        wd.stop()
        node.event("watchdog", seq=self.seq, t=self.reading.t, detail="plant stopping: torque off, brake on")
        braked = built(Applied, seq=-1, torque=[0.0] * node.dof, enable=False, brake=True)
        n = round(BRAKE_OUT / dt)
        tick = time.monotonic()
        for k in range(n + 1):
            if k:  # a braked cycle (k = 0: the state the loop stopped at, after its last command)
                self.reading = plant.step(wd.decide(self.reading.t)[0], None)
                self.seq += 1
                if node.realtime:
                    tick += dt
                    time.sleep(max(0.0, tick - time.monotonic()))
            state = self._state(braked if k else self.applied, True)
            self.trace.append(state)
            if self.seq % every == 0:
                node.publish("plant/state/chain", state)
            if self.seq % every == every - 1 or k == n:  # a chain period's trace, as in the loop, and the rest
                self._flush_trace()

    def _report(self) -> None:
        """The closing Event (with the in-plant servo's holds and brakes) and the log's summary."""
        node, x, seq, t = self.node, self.node.extra, self.seq, self.reading.t
        misses, overruns, timeouts = self.misses, self.overruns, self.timeouts
        link = (
            f", holds {x['holds']:.0f} ({x['hold_s']:.3f} s), brakes {x['brakes']:.0f} ({x['brake_s']:.3f} s)"
            if "holds" in x  # the position controller runs in this process and counts them
            else ""
        )
        detail = f"cycles {seq}, deadline misses {misses}, overruns {overruns}, command timeouts {timeouts}{link}"
        node.event("stopped", seq=seq, t=t, detail=detail)
        node.log(_period_jitter(self.stamps, self.n_stamps))
        node.log(
            f"done: {seq} cycles, plant time {t:.3f} s, deadline misses {misses}, overruns {overruns}, "
            f"command timeouts {timeouts}, wall {time.monotonic() - self.start:.2f} s"
        )
