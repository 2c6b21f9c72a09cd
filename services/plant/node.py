"""Plant node: the clock of the loop.

Each cycle k it publishes PlantState k and takes MotorCommand k (and, for the FMU, the
operator's HandCommand k), then steps the plant by one period.

* ``lockstep``: waits for command k (up to ``timeouts.lockstep_wait`` of wall time). A run is
  deterministic and goes as fast as the chain answers. When a wait times out the plant goes
  on at wall-clock pace, applying the command watchdog, until commands return.
* ``realtime``: steps on a wall-clock schedule at the plant rate; whatever arrived by the
  deadline is applied and a late command k counts as a deadline miss; a cycle that starts
  more than one period late resynchronises the schedule (an overrun) instead of bursting.

In both modes the watchdog turns the motors off and engages the brake once the newest
command is older than ``timeouts.command_stale`` of plant time.
"""

from __future__ import annotations

import collections
import importlib
import itertools
import time
from typing import Literal

from contracts import Event, HandCommand, MotorCommand, PlantState, PlantStatus, PlantTruth
from contracts.graph import SERVICES
from services.common.config import ConfigError
from services.common.robot import START_POSE
from services.plant.interface import HandInput, Plant, PlantReading
from services.plant.watchdog import CommandWatchdog
from services.runtime.node import Node, wait_alive
from services.runtime.options import ServiceOptions

STARTUP_TIMEOUT = 60.0  # s to wait for the other services' liveliness tokens
GUARD = 0.0002  # s before a realtime deadline reserved for stepping the plant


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


def _state(seq: int, r: PlantReading, source: Literal["fmu", "board"], misses: int, timeouts: int) -> PlantState:
    truth = None
    if r.ee is not None and r.contact_force is not None and r.qd_true is not None:
        truth = PlantTruth(ee=r.ee, contact_force=r.contact_force, qd=list(r.qd_true))
    return PlantState(
        seq=seq,
        time=r.t,
        q=list(r.q),
        qd=list(r.qd),
        force_raw=r.force_raw,
        status=PlantStatus(
            enabled=r.enabled,
            brake=r.brake,
            estop=r.estop,
            watchdog=r.watchdog,
            fault=r.fault,
            end_stop=r.end_stop,
            enabling=r.enabling,
            deadline_misses=misses,
            command_timeouts=timeouts,
        ),
        source=source,
        truth=truth,
    )


def serve(node: Node, opts: ServiceOptions) -> None:
    """Run the clock until the duration is reached or shut down."""
    k = node.keys
    d = node.deploy.deploy
    dt = 1.0 / d.rates.plant
    lockstep = d.mode == "lockstep"
    plant = make_plant(node, opts)
    try:
        node.subscribe(k.command, MotorCommand)
        if plant.needs_hand:
            node.subscribe(k.hand, HandCommand)
        others = [s for s in SERVICES if s != "plant" and any(s in h.services for h in d.hosts.values())]
        if not plant.needs_hand:
            others = [s for s in others if s != "operator"]
        missing = wait_alive(node, others, STARTUP_TIMEOUT)
        if missing:
            node.log(f"starting without {', '.join(missing)} (no liveliness token after {STARTUP_TIMEOUT:.0f} s)")
        _loop(node, plant, opts, dt, lockstep)
    finally:
        plant.close()


def _loop(node: Node, plant: Plant, opts: ServiceOptions, dt: float, lockstep: bool) -> None:
    k = node.keys
    d = node.deploy.deploy
    wd = CommandWatchdog(node.dof, d.timeouts.command_stale)
    hand: HandInput | None = None
    hand_seq, hand_time = -1, -1.0
    n_end = round(opts.duration / dt) if opts.duration > 0 else None
    misses = timeouts = 0
    degraded = False  # lockstep after a timed-out wait: pace on the wall clock until commands return
    reading = plant.reading()
    seq = 0
    was_stale = False
    start = time.monotonic()
    tick = start  # wall time cycle `seq` began (realtime schedule / degraded lockstep pacing)
    overruns = 0
    node.event("started", t=reading.t, detail=f"{plant.source} plant, {d.mode}, {d.rates.plant:g} Hz")
    # wall time of each state publish, for the period jitter figure (the last 100 s: bounded)
    stamps: collections.deque[float] = collections.deque(maxlen=100_000)
    while node.running and (n_end is None or seq <= n_end):
        stamps.append(time.monotonic())
        node.publish(k.plant_state, _state(seq, reading, plant.source, misses, timeouts))
        if n_end is not None and seq == n_end:
            break
        # ------------------------------------------------ collect command seq (and hand seq)
        if lockstep:
            deadline = time.monotonic() + (dt if degraded else d.timeouts.lockstep_wait)
        else:
            deadline = tick + dt - GUARD
        while node.running and (wd.last_seq < seq or (plant.needs_hand and hand_seq < seq)):
            item = node.next(deadline - time.monotonic())
            if item is None:
                if time.monotonic() >= deadline:
                    break
                continue
            msg = item[1]
            if isinstance(msg, MotorCommand):
                wd.accept(msg.seq, msg.time, tuple(msg.torque), msg.enable, msg.brake)
            elif isinstance(msg, HandCommand) and msg.seq > hand_seq:
                hand = HandInput(msg.anchor, msg.anchor_velocity, msg.engaged)
                hand_seq, hand_time = msg.seq, msg.time
        if wd.last_seq < seq or (plant.needs_hand and hand_seq < seq):
            if lockstep:
                if not degraded:
                    timeouts += 1
                    what = "command" if wd.last_seq < seq else "hand command"
                    detail = f"no {what} for cycle {seq}: pacing on the wall clock"
                    node.event("watchdog", seq=seq, t=reading.t, detail=detail)
                degraded = True
            elif wd.last_seq < seq:
                misses += 1
        elif lockstep:
            degraded = False
        act, stale = wd.decide(reading.t)
        if stale != was_stale:
            what = "stale: torque off, brake on" if stale else "back: torque on"
            node.event("watchdog", seq=seq, t=reading.t, detail=f"motor commands {what}")
            was_stale = stale
        if hand is not None and reading.t - hand_time > d.timeouts.command_stale:
            hand = None  # the operator went silent: the hand lets go (enabling switch released)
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
    node.publish(
        k.events(node.name),
        Event(
            seq=seq,
            time=reading.t,
            kind="stopped",
            service=node.name,
            detail=f"cycles {seq}, deadline misses {misses}, overruns {overruns}, command timeouts {timeouts}",
        ),
    )
    periods = sorted(b - a for a, b in itertools.pairwise(stamps)) or [0.0]
    p50, p99 = periods[len(periods) // 2], periods[int(0.99 * len(periods))]
    jitter = f"cycle period p50 {p50 * 1e6:.0f} us, p99 {p99 * 1e6:.0f} us, max {periods[-1] * 1e6:.0f} us"
    node.log(jitter)
    node.log(
        f"done: {seq} cycles, plant time {reading.t:.3f} s, deadline misses {misses}, overruns {overruns}, "
        f"command timeouts {timeouts}, wall {time.monotonic() - start:.2f} s"
    )
