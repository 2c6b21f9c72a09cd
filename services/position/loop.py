"""The position controller's servo cycle: PlantState k + the setpoint due at t_k -> MotorCommand k.

One :class:`PositionLoop` runs wherever the deploy file puts the servo loop (``servo``):
in the position service's own process (``process``: :mod:`services.position.node` takes each
state from the bus and publishes the command), or in the plant's process (``in_plant``: the
plant calls :meth:`PositionLoop.step` between publishing state k and stepping, with no servo
message on the bus). Either way it takes the setpoints from the bus through the node it is
given, and says what it does in that node's Events and LoopStats.

A setpoint says where the arm should be at its ``time`` (one chain period after the
measurement it came from); the loop takes the newest setpoint whose time has come, from the
source that drives (:class:`~services.position.core.SetpointArbiter`: a replay wins over
guiding, ``idle`` holds), and follows the smooth 1 kHz reference
:class:`~services.position.core.Reference` reconstructs from it. In lockstep it waits (up to
half the plant's lockstep wait of wall time) for exactly the setpoint due at this cycle, so
runs are deterministic; in realtime it uses what has arrived.

The hand chain's setpoints are the heartbeat of a tiered link watchdog
(:class:`~services.position.core.GuidingLatch`, its times in :class:`~services.position.core.LinkTiers`):
late setpoints make the controller hold the arm at the measured pose, and guiding resumes by
itself from a setpoint of the held pose; a lost chain brakes the arm, and guiding resumes only
after the enabling switch is released and pressed again. Each transition is an Event; each
command says whether the arm is held (``holding``, ``setpoint_age``), so the recording shows it
and the impedance re-anchors; the LoopStats' extra counts ``holds``, ``brakes`` and the time in
each (``hold_s``, ``brake_s``) beside ``stale_setpoint_fraction``.

A replay setpoint more than a joint-speed-limited step from the measured pose
(:class:`~services.position.core.ReplayBound`) is refused, not followed: the controller holds
the arm where it is, counts it (``replay_refused`` in the LoopStats' extra) and says so in an
``invalid_input`` Event (the first ten, then every thousandth).
"""

from __future__ import annotations

import math

from contracts import JointSetpoint, MotorCommand, PlantState, built
from services.position.core import (
    MODE_RANK,
    Gate,
    GuidingLatch,
    PositionConfig,
    PositionController,
    PositionInput,
    PositionOutput,
    Reference,
    ReplayBound,
    SetpointArbiter,
)
from services.runtime.inputs import Input
from services.runtime.node import Node
from services.runtime.options import ServiceOptions

REPLAY_HOLDOFF = 0.05  # s of plant time a replay keeps the controller after its last setpoint
REPLAY = MODE_RANK["replay"]


class PositionLoop:
    """The servo cycle of the position controller, on ``node`` (its setpoint input, Events, stats)."""

    def __init__(self, node: Node, opts: ServiceOptions) -> None:
        rates = node.deploy.deploy.rates
        self.node = node
        self.every = rates.chain_every
        self.dt = 1.0 / rates.plant
        self.input_wait = node.deploy.deploy.timeouts.servo_wait  # lockstep: then the setpoint is absent
        self.cfg = cfg = node.gains("position", PositionConfig)
        node.require_joints("position.joints", len(cfg.joints))
        self.ctrl = PositionController(cfg, tuple(j.motor.torque_max for j in node.robot.joints))
        self.ref = Reference(node.dof, blend=rates.chain_period, horizon=cfg.setpoint_timeout)
        self.arbiter = arbiter = SetpointArbiter(REPLAY_HOLDOFF)
        speeds = cfg.speed_limits()
        node.require_joints("position.joint_speed_max", len(speeds))
        # a step for one lost setpoint at most (the reference extrapolated along qd_des meanwhile)
        span = min(2.0 * rates.chain_period, max(cfg.setpoint_timeout, rates.chain_period))
        self.bound = ReplayBound(speeds, cfg.replay_tolerance, rates.chain_period, span)
        self.replay_refused = 0  # replay setpoints refused by the bound, over the node's life
        node.extra["replay_refused"] = 0.0
        # the link watchdog's counts over the node's life (LoopStats extra): holds, brakes, time in each
        self.holds_before = self.brakes_before = 0
        self.hold_s_before = self.brake_s_before = 0.0
        self.latch = self._latch()
        # lockstep with a replay started for this run: two sources answer every chain tick (the
        # replay, which wins, and the impedance, which says idle); a cycle waits for both, so
        # which came first cannot change the run, and the hand chain, which nothing else
        # waits for while a replay drives, stays within a tick of the plant
        self.replay_expected = "replay" in opts.expect
        self.newest_replay = -1  # seq of the newest replay-ranked setpoint that came
        self.newest_chain = -1  # seq of the newest setpoint of the hand chain (the impedance)

        def on_put(sp: JointSetpoint) -> None:
            arbiter.note(sp.mode, sp.time)
            if MODE_RANK[sp.mode] == MODE_RANK["replay"]:
                self.newest_replay = max(self.newest_replay, sp.seq)
            else:
                self.newest_chain = max(self.newest_chain, sp.seq)

        self.setpoints: Input[JointSetpoint] = node.input(
            "setpoint", keep=4, prefer=lambda new, old: arbiter.prefer(new.mode, old.mode), on_put=on_put
        )
        self.current: JointSetpoint | None = None  # the setpoint the reference follows
        self.seen = -1.0  # plant time [s] the current setpoint came (became due here): the heartbeat
        self.waiting = True  # lockstep: wait for due setpoints (False after a wait timed out, until one comes)
        self.holding = False
        self.safety_stop = False  # the plant's safety monitor holds the arm (status.safety_stop)
        self.replay_stopped = False  # a safety stop came during the replay that drives: it drives no more
        self.stale_cycles = self.guiding_cycles = 0
        self.runs = node.new_runs

    def _keep_counts(self) -> None:
        """Carry the latch's hold and brake counts over to its successor (a new run)."""
        latch = self.latch
        self.holds_before += latch.holds
        self.hold_s_before += latch.hold_s
        self.brakes_before += latch.brakes
        self.brake_s_before += latch.brake_s

    def _latch(self) -> GuidingLatch:
        return GuidingLatch(self.cfg.tiers(), self.cfg.resume_tolerance)

    def _due(self, seq: int, t: float) -> JointSetpoint | None:
        """The setpoint of tick ``seq`` if it has come from the source that drives at time ``t`` [s]."""
        sp = self.setpoints.get(seq)
        return sp if sp is not None and self.arbiter.admits(sp.mode, t) else None

    def _bounded(self, st: PlantState, sp: JointSetpoint) -> bool:
        """Whether replay setpoint ``sp`` is within its step of the measured pose of ``st``;
        if not, count it and say so (rate-limited: a flood is counted, not amplified)."""
        why = self.bound.check(st.time, st.q, sp.q_des, sp.qd_des, sp.time)
        if why is None:
            return True
        self.replay_refused += 1
        n = self.replay_refused
        self.node.extra["replay_refused"] = float(n)
        if n <= 10 or n % 1000 == 0:
            detail = (
                f"setpoint: {sp.mode} setpoint seq {sp.seq} {why.text()}: refused, holding the arm: "
                f"replay_refused ({n})"
            )
            self.node.log(detail)
            value = why.off if math.isfinite(why.off) else None
            self.node.event("invalid_input", seq=st.seq, t=st.time, detail=detail[:1000], value=value)
        return False

    def step(self, st: PlantState) -> MotorCommand:
        """The command answering state ``st`` (its ``seq`` and ``time``)."""
        if self.node.new_runs != self.runs:  # the plant restarted: nothing of the old run drives the arm
            self._new_run()
        self._await_due(st)
        self._take(st)
        gate = self._gate(st)
        c = self.current
        drive = c is not None and c.mode != "idle" and self.ref.active
        out = self._control(st, drive, gate.brake)
        stale = self._note_stale(st, drive and out.holding) or gate.hold  # a replay's (the latch holds guiding)
        age_s = self._count(st, stale)
        # built every cycle: over the bus the plant validates it on decode; in the plant's process
        # its command watchdog takes it only with one finite torque per joint (CommandWatchdog.accept)
        return built(
            MotorCommand,
            epoch=self.node.run.epoch,  # stamped here: Node.publish would copy it to stamp it
            seq=st.seq,
            time=st.time,
            torque=list(out.torque),
            enable=out.enable,
            brake=gate.brake,
            setpoint_age=max(age_s, 0.0) if age_s is not None else None,
            holding=stale or gate.brake,
        )

    def _new_run(self) -> None:
        """Forget the old run: no setpoint, reference or replay of it drives the arm, and the
        arm stays braked until the enabling switch is pressed again."""
        self.runs, self.current, self.waiting, self.holding = self.node.new_runs, None, True, False
        self.replay_stopped = False
        self.ref.reset()
        self.ctrl.reset()
        self.arbiter.reset()
        self.bound.reset()
        self._keep_counts()
        self.latch = self._latch()  # braked until re-pressed

    def _await_due(self, st: PlantState) -> None:
        """Lockstep: wait for the setpoint due at ``st`` (or a later one); after a wait that
        times out, hold position and stop waiting until a new setpoint comes."""
        node, setpoints = self.node, self.setpoints
        due = (st.seq // self.every - 1) * self.every  # the tick whose setpoint is due now (time <= t_k)
        t = st.time
        if node.realtime or due < 0 or not self.waiting:
            return

        def arrived() -> bool:
            # or a later one came: the due one went by (before a restarted controller subscribed,
            # or while it lagged) and waiting for it would only put it further behind the plant
            sp = self._due(due, t)
            if self.replay_expected:
                replay = (sp is not None and MODE_RANK[sp.mode] == REPLAY) or self.newest_replay > due
                return replay and self.newest_chain >= due
            newest = setpoints.newest
            return sp is not None or (newest is not None and newest.seq > due)

        if not node.wait(arrived, self.input_wait) and node.running and self.current is not None:
            self.waiting = False
            node.event("watchdog", seq=st.seq, t=t, detail=f"setpoint {due} missing: holding position")

    def _take(self, st: PlantState) -> None:
        """Follow the newest setpoint due at ``st`` from the source that drives, if it is new:
        idle, or a replay setpoint out of its bound, holds the arm where it is."""
        t, ref, arbiter = st.time, self.ref, self.arbiter
        sp = self.setpoints.newest_due(t, lambda m: arbiter.admits(m.mode, t))
        cur = self.current
        if sp is None or (cur is not None and sp.seq == cur.seq and sp.mode == cur.mode):
            return
        self.waiting = True
        if MODE_RANK[sp.mode] != REPLAY:
            self.bound.reset()  # the next replay setpoint is a replay's first
        if sp.mode == "idle":
            ref.reset()
        elif MODE_RANK[sp.mode] == REPLAY and not self._bounded(st, sp):
            ref.reset()  # refused: hold the arm where it is
        else:
            ref.take(st.time, tuple(sp.q_des), tuple(sp.qd_des), sp.time)
        self.current, self.seen = sp, t

    def _gate(self, st: PlantState) -> Gate:
        """The link watchdog's verdict on the current setpoint at ``st``; a safety stop of the
        plant holds the arm, and stops the replay that drives (it drives no more)."""
        node, t, c = self.node, st.time, self.current
        if st.status.safety_stop and not self.safety_stop:  # the plant's monitor stopped the arm
            self.latch.hold("safety stop")
        self.safety_stop = st.status.safety_stop
        gate = self.latch.step(
            t,
            st.q,
            c.mode if c else None,
            c.source_time if c else -1.0,
            c.q_des if c else st.q,
            self.seen,
            c.time if c else None,
        )
        if gate.event:
            node.event("watchdog", seq=st.seq, t=t, detail=gate.event, value=gate.value)
        replaying = c is not None and MODE_RANK[c.mode] == REPLAY
        if st.status.safety_stop and replaying and not self.replay_stopped:
            # the replay streams on in plant time while the arm is held: following it after the
            # release would drive the arm at full torque to where the replay has got to
            self.replay_stopped = True
            node.event("watchdog", seq=st.seq, t=t, detail="safety stop during a replay: the replay is stopped")
        elif not replaying:
            self.replay_stopped = False  # that replay is over: a new one may drive
        if not gate.follow or self.replay_stopped:
            self.ref.reset()
        return gate

    def _control(self, st: PlantState, drive: bool, brake: bool) -> PositionOutput:
        """The controller's output at ``st``: along the reference while ``drive``, else holding
        the measured pose; the motors off on an e-stop, a fault, a ``brake`` or a safety stop."""
        c = self.current
        if drive and c is not None:
            q_des, qd_des = self.ref.at(st.time)
            sp_time = c.time
        else:
            q_des, qd_des, sp_time = tuple(st.q), (0.0,) * self.node.dof, -1.0
        enable = not (st.status.estop or st.status.fault or brake or st.status.safety_stop)
        return self.ctrl.step(
            PositionInput(t=st.time, q=tuple(st.q), q_des=q_des, qd_des=qd_des, setpoint_time=sp_time, enable=enable),
            self.dt,
        )

    def _note_stale(self, st: PlantState, stale: bool) -> bool:
        """Say when the setpoints that drive go ``stale`` (the controller holds the arm) and when
        they come back; returns ``stale``."""
        if stale != self.holding:
            self.holding = stale
            c = self.current
            age = st.time - c.time if c is not None else 0.0
            what = f"setpoints stale (newest {age * 1e3:.0f} ms old): holding the arm" if stale else "setpoints back"
            self.node.event("watchdog", seq=st.seq, t=st.time, detail=what)
        return stale

    def _count(self, st: PlantState, stale: bool) -> float | None:
        """Count a ``stale`` cycle and put the LoopStats' extra figures; returns the current
        setpoint's age at ``st`` [s] (None: none, or idle)."""
        node, latch, c = self.node, self.latch, self.current
        self.setpoints.stale += stale
        if st.status.enabling and not st.status.safety_stop:  # a safety stop is counted as such
            self.guiding_cycles += 1
            self.stale_cycles += stale
        node.extra["holds"] = float(self.holds_before + latch.holds)
        node.extra["hold_s"] = self.hold_s_before + latch.hold_s
        node.extra["brakes"] = float(self.brakes_before + latch.brakes)
        node.extra["brake_s"] = self.brake_s_before + latch.brake_s
        age_s = st.time - c.source_time if c is not None and c.mode != "idle" else None
        node.extra["stale_setpoint_fraction"] = self.stale_cycles / self.guiding_cycles if self.guiding_cycles else 0.0
        node.extra["setpoint_age_ms"] = (age_s or 0.0) * 1e3
        return age_s
