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
from typing import Literal

from contracts import Applied, HandCommand, MotorCommand, PlantState, PlantStatus, PlantTrace, PlantTruth, built
from contracts.graph import SERVICES
from services.common.config import ConfigError
from services.common.limits import SafetySectionView, ServoGainsView, limits_for
from services.common.robot import START_POSE
from services.plant.interface import HandInput, Plant, PlantReading, ServoController
from services.plant.safety import SafetyMonitor
from services.plant.watchdog import CommandWatchdog
from services.runtime import shutdown
from services.runtime.node import Input, Node, wait_alive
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


#: PlantStatus fields in the order of :func:`_state`'s key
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
#: The last status :func:`_state` built, by its field values: the status changes a few times a
#: run, the state every cycle, and a built message is never changed in place, so the states
#: of unchanged cycles share one PlantStatus (the same JSON).
_last_status: list[tuple[tuple[bool | int, ...], PlantStatus]] = []


def _state(
    epoch: int,
    seq: int,
    r: PlantReading,
    source: Literal["fmu", "board"],
    misses: int,
    timeouts: int,
    applied: Applied,
    stopped: bool = False,
    safety_stop: bool = False,
) -> PlantState:
    # built, not validated: our own output, every cycle; every receiver validates it on decode
    truth = None
    if r.ee is not None and r.contact_force is not None and r.qd_true is not None:
        truth = built(PlantTruth, ee=r.ee, contact_force=r.contact_force, qd=list(r.qd_true))
    key = (
        r.enabled,
        r.brake,
        r.estop or stopped,
        r.watchdog,
        r.fault,
        r.end_stop,
        r.enabling,
        safety_stop,
        misses,
        timeouts,
    )
    if _last_status and _last_status[0][0] == key:
        status = _last_status[0][1]
    else:
        status = built(PlantStatus, **dict(zip(_STATUS_FIELDS, key, strict=True)))
        _last_status[:] = [(key, status)]
    return built(
        PlantState,
        epoch=epoch,
        seq=seq,
        time=r.t,
        q=list(r.q),
        qd=list(r.qd),
        force_raw=r.force_raw,
        status=status,
        source=source,
        applied=applied,
        truth=truth,
    )


def _brake_out(
    node: Node,
    plant: Plant,
    wd: CommandWatchdog,
    seq: int,
    reading: PlantReading,
    applied: Applied,
    trace: list[PlantState],
    counts: tuple[int, int],
) -> tuple[int, PlantReading]:
    """Run :data:`BRAKE_OUT` of plant time with the torque off and the brake on (at the plant's
    rate in realtime), from cycle ``seq`` (its ``reading``, after ``applied``), publishing the
    states and the trace; ``counts``: deadline misses, command timeouts. Returns the last cycle."""
    d = node.deploy.deploy
    dt, every = 1.0 / d.rates.plant, d.rates.chain_every
    wd.stop()
    node.event("watchdog", seq=seq, t=reading.t, detail="plant stopping: torque off, brake on")
    braked = built(Applied, seq=-1, torque=[0.0] * node.dof, enable=False, brake=True)
    n = round(BRAKE_OUT / dt)
    tick = time.monotonic()
    for k in range(n + 1):
        if k:  # a braked cycle (k = 0: the state the loop stopped at, after its last command)
            reading = plant.step(wd.decide(reading.t)[0], None)
            seq += 1
            if node.realtime:
                tick += dt
                time.sleep(max(0.0, tick - time.monotonic()))
        state = _state(node.run.epoch, seq, reading, plant.source, *counts, braked if k else applied, True)
        trace.append(state)
        if seq % every == 0:
            node.publish("plant/state/chain", state)
        if seq % every == every - 1 or k == n:  # a chain period's trace, as in the loop, and the rest
            node.publish("plant/trace", PlantTrace(epoch=node.run.epoch, seq=seq, time=reading.t, states=trace))
            trace = []
    return seq, reading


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
        _loop(node, plant, opts, commands, hands, local, monitor)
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


def _loop(
    node: Node,
    plant: Plant,
    opts: ServiceOptions,
    commands: Input[MotorCommand] | None,
    hands: Input[HandCommand] | None,
    local: ServoController | None = None,
    monitor: SafetyMonitor | None = None,
) -> None:
    d = node.deploy.deploy
    stops = node.input("pendant/stop", keep=2)  # any valid stop request brakes: it only makes things safer
    dt = 1.0 / d.rates.plant
    every = d.rates.chain_every
    lockstep = not node.realtime
    wd = CommandWatchdog(node.dof, d.timeouts.command_stale)
    hand_stale = d.timeouts.hand_stale
    if monitor is not None:  # in every LoopStats; it changes only with a safety stop's Event
        node.extra["safety_stops"] = float(monitor.stops)
    n_end = round(opts.duration / dt) if opts.duration > 0 else None
    misses = timeouts = 0
    degraded = False  # lockstep after a timed-out wait: pace on the wall clock until commands return
    hand_absent = False  # lockstep after a timed-out wait for a hand: do not wait for hands
    reading = plant.reading()
    seq = 0
    was_stale = False
    start = time.monotonic()
    tick = start  # wall time cycle `seq` began (realtime schedule / degraded lockstep pacing)
    overruns = 0
    node.settle()  # start-up is over: no full garbage collection of it inside the loop
    applied = Applied(torque=[0.0] * node.dof)
    last: MotorCommand | None = None
    trace: list[PlantState] = []  # this chain period's states, for the recorder
    node.event(
        "started",
        t=reading.t,
        detail=f"{plant.source} plant, {d.mode}, {d.rates.plant:g} Hz, chain {d.rates.chain:g} Hz",
    )
    # wall time of each state publish, for the period jitter figure: a ring of the last
    # STAMPS, allocated here at its full size, so the process does not grow while it fills
    stamps = array.array("d", bytes(8 * STAMPS))
    n_stamps = 0
    while node.running and (n_end is None or seq <= n_end):
        now = time.monotonic()
        stamps[n_stamps % STAMPS] = now
        n_stamps += 1
        node.run.tick(seq, reading.t, now)
        held = monitor is not None and monitor.stopped
        state = _state(node.run.epoch, seq, reading, plant.source, misses, timeouts, applied, wd.stopped, held)
        trace.append(state)
        if seq % every == 0:
            node.publish("plant/state/chain", state)
        elif local is None:  # the servo states are for the position service only
            node.publish("plant/state/servo", state)
        mine: MotorCommand | None = None
        if local is not None:  # the position controller, here: what came meanwhile first (setpoints, hands)
            node.route_pending()
            mine = local.step(state)  # in lockstep it waits for its setpoint
        if seq % every == every - 1 or (n_end is not None and seq == n_end):
            node.publish("plant/trace", PlantTrace(epoch=node.run.epoch, seq=seq, time=state.time, states=trace))
            trace = []
        if n_end is not None and seq == n_end:
            break
        # ------------------------------------------------ collect command seq (and the hand due now)
        due = (seq // every - 1) * every  # the chain tick whose hand command is due at this cycle
        if lockstep:
            deadline = time.monotonic() + (dt if degraded else d.timeouts.lockstep_wait)
        else:
            deadline = tick + dt - GUARD

        def has_command(s: int = seq, mine: MotorCommand | None = mine) -> bool:
            return mine is not None or (commands is not None and commands.get(s) is not None)

        def has_hand(h_due: int = due, absent: bool = hand_absent) -> bool:
            return hands is None or h_due < 0 or not lockstep or absent or hands.get(h_due) is not None

        # the usual realtime cycle has both (the command from the controller here): no wait
        have_command = has_command()
        if not (have_command and has_hand()):
            node.wait(lambda: has_command() and has_hand(), max(0.0, deadline - time.monotonic()))
            have_command = has_command()  # nothing is routed to the inputs after this wait
        if mine is not None and wd.accept(seq, reading.t, tuple(mine.torque), mine.enable, mine.brake):
            last = mine
        for s, c in commands.items() if commands is not None else ():
            # a command answers one of this plant's states: its time is that state's, not its claim
            t_s = reading.t - (seq - s) * dt
            if s <= seq and wd.accept(s, t_s, tuple(c.torque), c.enable, c.brake):
                last = c
        node.cycles += 1
        node.maybe_publish_stats()
        if lockstep and hands is not None and due >= 0:
            # a missing hand is waited for once; then the hand lets go (hand_stale) and the loop
            # goes on without waiting for it until hand commands come again
            got = hands.get(due) is not None
            if not got and not hand_absent:
                timeouts += 1
                node.event(
                    "watchdog", seq=seq, t=reading.t, detail=f"no hand command for cycle {seq}: going on without"
                )
            hand_absent = not got
        if not have_command:
            if lockstep:
                if not degraded:
                    timeouts += 1
                    detail = f"no command for cycle {seq}: pacing on the wall clock"
                    node.event("watchdog", seq=seq, t=reading.t, detail=detail)
                degraded = True
            else:
                misses += 1
        elif lockstep:
            degraded = False
        if stops.newest is not None and wd.stop():
            node.event("watchdog", seq=seq, t=reading.t, detail="stop requested (pendant): torque off, brake on")
        act, stale = wd.decide(reading.t)
        if stale != was_stale:
            what = "stale: torque off, brake on" if stale else "back: torque on"
            node.event("watchdog", seq=seq, t=reading.t, detail=f"motor commands {what}")
            was_stale = stale
        if monitor is not None:  # the measured arm, after everything else decided: it only adds braking
            power = not (stale or wd.stopped or reading.estop or reading.fault)
            verdict = monitor.step(
                (reading.q[0], reading.q[1]),
                (reading.qd[0], reading.qd[1]),
                reading.force_raw,
                reading.enabling,
                act,
                power,
            )
            act = verdict.act
            if verdict.event:
                node.event("safety", seq=seq, t=reading.t, detail=verdict.event, value=verdict.value)
                node.extra["safety_stops"] = float(monitor.stops)
        hand = _hand_at(_hand_due(hands, reading.t), reading.t, hand_stale) if hands else None
        if hands is not None and hand is None and hands.newest is not None:
            hands.stale += 1  # hand commands came, but none fresh: the hand lets go
        applied = built(
            Applied,
            seq=-1 if stale else wd.last_seq,
            torque=list(act.torque),
            enable=act.enable,
            brake=act.brake,
            setpoint_age=None if stale or last is None else last.setpoint_age,
            holding=False if stale or last is None else last.holding,
        )
        reading = plant.step(act, hand)
        seq += 1
        if not lockstep or degraded:
            tick += dt
            wait = tick - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            elif wait < -dt:  # more than a cycle behind: resynchronise instead of bursting
                overruns += 1
                tick = time.monotonic()
    if not node.running:  # stopped by a signal mid-run: brake the arm, and record it, before letting go
        with shutdown.deferred():
            seq, reading = _brake_out(node, plant, wd, seq, reading, applied, trace, (misses, timeouts))
    x = node.extra
    link = (
        f", holds {x['holds']:.0f} ({x['hold_s']:.3f} s), brakes {x['brakes']:.0f} ({x['brake_s']:.3f} s)"
        if "holds" in x  # the position controller runs in this process and counts them
        else ""
    )
    node.event(
        "stopped",
        seq=seq,
        t=reading.t,
        detail=f"cycles {seq}, deadline misses {misses}, overruns {overruns}, command timeouts {timeouts}{link}",
    )
    first = n_stamps % STAMPS if n_stamps > STAMPS else 0
    ordered = stamps[first:] + stamps[:first] if n_stamps > STAMPS else stamps[:n_stamps]
    periods = sorted(b - a for a, b in itertools.pairwise(ordered)) or [0.0]
    p50, p99 = periods[len(periods) // 2], periods[int(0.99 * len(periods))]
    jitter = f"cycle period p50 {p50 * 1e6:.0f} us, p99 {p99 * 1e6:.0f} us, max {periods[-1] * 1e6:.0f} us"
    node.log(jitter)
    node.log(
        f"done: {seq} cycles, plant time {reading.t:.3f} s, deadline misses {misses}, overruns {overruns}, "
        f"command timeouts {timeouts}, wall {time.monotonic() - start:.2f} s"
    )
