"""Impedance node: ForceSample j + DampingCommand j -> JointSetpoint j, at the chain's rate.

The force sample carries the pose and switch state it was measured at, so the impedance needs
no PlantState. The setpoint is where the arm should be one chain period later (its ``time``);
``source_time`` is the time of the measurement. In lockstep the node waits (up to
``timeouts.chain_wait`` of wall time) for the damping command of the same tick, so runs are
deterministic; a command still missing is then handled by the core's staleness rule
(``fallback_damping``) and the node stops waiting until commands return. In realtime it
computes as soon as the force sample arrives, with the newest damping command (a backlog of
force samples is passed over: only the newest counts, and none older than ``BACKLOG_AGE`` by the
node's own clock; one older than ``force_timeout`` counts as stale — after a stall the core
starts again from the measured pose).

With the enabling switch released and the setpoint at rest it publishes mode ``idle`` (the
position controller holds the arm) and follows the measured pose, so guiding starts from
wherever the arm is when the switch is pressed again — also after a replay moved it.

The pendant may switch between the supervised law and the baseline (``pendant/supervisor``):
only with the simulated FMU plant (a real robot keeps the law it was started with: the
baseline makes it less safe), and only while idle (nobody guides, the arm at rest), so the law
never changes under a hand. Each switch is an Event; ``extra.supervised`` (1/0) in the loop
statistics says which law runs.

The setpoint is built from the core's output without validating it again
(:func:`services.common.reply.reply`, with the run's epoch, so publishing copies nothing): the
core bounds every figure (angles, speeds), and the position controller validates the message
on decode.
"""

from __future__ import annotations

import time

from contracts import DampingCommand, ForceSample, JointSetpoint
from services.common.limits import ServoGainsView, limits_for
from services.common.reply import reply
from services.common.robot import PlanarArm
from services.impedance.core import Impedance, ImpedanceConfig, ImpedanceInput, ImpedanceOutput, pendant_law
from services.runtime.node import Node
from services.runtime.options import ServiceOptions

REST_SPEED = 1e-4  # m/s: below this, a setpoint with the enabling switch released is at rest
BACKLOG_AGE = 0.1  # s: a force sample this old by the node's clock is a stall's backlog: passed over


def serve(node: Node, opts: ServiceOptions) -> None:
    """Serve until shut down."""
    stage = _Stage(node, opts)
    while node.running:
        stage.tick()


def _starting_law(node: Node, opts: ServiceOptions) -> tuple[ImpedanceConfig, ImpedanceConfig]:
    """The law this run starts with, and the supervised law the pendant may switch back to.

    On a real robot (``unsafe_baseline`` false) the hard layer stays on: the gains file cannot
    turn it off there, nor can the baseline (``--supervisor off``: conventional impedance
    control), which then turns the supervisors off only. Each such case is logged as a warning.
    """
    d = node.deploy.deploy
    cfg = law = node.gains("impedance", ImpedanceConfig)
    keep = d.keeps_layer(False)  # a baseline on a real robot keeps the hard layer
    if keep and not cfg.safety.enabled:  # nor can the gains file turn it off there
        node.log("warning: impedance.safety.enabled is false: ignored on a real robot (unsafe_baseline: false)")
        cfg = law = cfg.model_copy(update={"safety": cfg.safety.model_copy(update={"enabled": True})})
    if not opts.supervisor:  # the baseline: conventional impedance control
        cfg = cfg.baseline(keep_layer=keep)
        if keep:
            node.log(
                "warning: baseline on a real robot: supervisors off; the hard layer and the safety monitor stay on"
            )
        elif d.plant == "board":
            node.log("WARNING: unsafe_baseline: supervisors, hard layer and safety monitor OFF on a real robot")
    return cfg, law


class _Stage:
    """The impedance stage of the hand chain: its inputs, its core and what it keeps between ticks."""

    def __init__(self, node: Node, opts: ServiceOptions) -> None:
        self.node = node
        d = node.deploy.deploy
        self.dt = d.rates.chain_period
        self.wait = d.timeouts.chain_wait  # s of wall time a lockstep tick waits for its damping
        cfg, self.law = _starting_law(node, opts)
        self.arm = PlanarArm(node.robot)
        self.limits = limits_for(
            node.robot, node.gains("position", ServoGainsView).joints, d.rates.plant, self.law.safety
        )
        self.imp = Impedance.for_arm(cfg, self.arm, self.limits)
        self.supervised = opts.supervisor
        self.simulated = d.plant == "fmu"
        self.refused = False
        node.extra["supervised"] = float(self.supervised)
        self.modes = node.input("pendant/supervisor", keep=2)
        self.force = node.input("sensor/force")
        self.damping = node.input("supervisor/damping")
        self.damping_absent = False  # a lockstep wait timed out: do not wait again until commands return
        self.runs = node.new_runs

    def tick(self) -> None:
        """Take the next force sample (if one comes within 0.1 s) and publish its setpoint."""
        node = self.node
        f: ForceSample | None = node.next(self.force, 0.1, latest=node.realtime)
        if f is None:
            return
        if node.new_runs != self.runs:  # the plant restarted: start again from the measured pose
            self.runs, self.damping_absent = node.new_runs, False
            self.imp.reset()
        now = self._now(f)
        if now is None:
            return
        dc = self._damping_for(f)
        out = self.imp.step(_core_input(f, now, dc), self.dt)
        self.force.stale += out.force_stale
        self.damping.stale += out.damping_stale
        idle = not f.enabling and abs(out.v_des[0]) + abs(out.v_des[1]) < REST_SPEED
        if idle:  # nothing to drive: the next guiding starts from the measured pose
            self.imp.reset()
            self._pendant_switch(f)
        node.publish("setpoint", _setpoint(f, out, idle, node.run.epoch, self.dt))

    def _now(self, f: ForceSample) -> float | None:
        """This tick's time [s] on the node's own clock, never on a message's claim: in realtime
        the sample's time plus how long it has waited here since it arrived; in lockstep the
        clock is the messages. None for a sample far behind the run's clock (a stall's backlog):
        it is passed over, not replayed."""
        now = f.time
        if self.node.realtime:
            wall = time.monotonic()
            now += max(0.0, wall - (self.force.arrived(f.seq) or wall))
            if self.node.clock() - f.time > BACKLOG_AGE:
                self.force.skipped += 1
                return None
        return now

    def _damping_for(self, f: ForceSample) -> DampingCommand | None:
        """The damping command to use with ``f``: in lockstep the one of the same tick, waited
        for (up to ``wait``) unless the last wait timed out; in realtime the newest."""
        node, seq = self.node, f.seq
        if (
            not node.realtime
            and not self.damping_absent
            and not node.wait(lambda: self.damping.get(seq) is not None, self.wait)
        ):
            self.damping_absent = node.running
            if self.damping_absent:
                node.event("watchdog", seq=seq, t=f.time, detail=f"damping {seq} missing: fallback damping")
        dc: DampingCommand | None = self.damping.get(f.seq) if not node.realtime else self.damping.newest
        if dc is not None:
            self.damping_absent = False
        return dc

    def _pendant_switch(self, f: ForceSample) -> None:
        """While idle: switch to the law the pendant asks for, where it may have it (one Event
        per switch; a refusal, once)."""
        want = self.modes.newest
        if want is None or want.supervised == self.supervised:
            return
        asked = pendant_law(self.law, want.supervised, self.simulated)
        if asked is None:
            if not self.refused:
                self.refused = True
                self.node.event(
                    "invalid_input", seq=f.seq, t=f.time, detail="baseline refused: only with the FMU plant"
                )
            return
        self.supervised = want.supervised
        self.imp = Impedance.for_arm(asked, self.arm, self.limits)
        self.node.extra["supervised"] = float(self.supervised)
        what = "supervised" if self.supervised else "baseline: conventional impedance control, safety layer off"
        self.node.event("started", seq=f.seq, t=f.time, detail=f"impedance law: {what} (pendant)")


def _core_input(f: ForceSample, now: float, dc: DampingCommand | None) -> ImpedanceInput:
    """The core's input at time ``now`` [s]: the sample ``f`` (a taring sensor's force counts
    as invalid and as a released switch) and the damping command ``dc`` (None: none yet)."""
    return ImpedanceInput(
        t=now,
        q=(f.q[0], f.q[1]),
        force=f.force,
        force_valid=f.valid and not f.taring,
        force_time=f.time,
        b_c=dc.b_c if dc else 0.0,
        b_j=(dc.b_j[0], dc.b_j[1]) if dc else (0.0, 0.0),
        damping_time=dc.time if dc else -1.0,
        engaged=f.engaged,
        enabling=f.enabling and not f.taring,
    )


def _setpoint(f: ForceSample, out: ImpedanceOutput, idle: bool, epoch: int, dt: float) -> JointSetpoint:
    """The setpoint for one chain period ``dt`` [s] after ``f``: the core's, or, ``idle``, the
    measured pose at rest (mode ``idle``: the position controller holds the arm)."""
    if idle:
        q_des, qd_des, mode = list(f.q), [0.0, 0.0], "idle"
    else:
        q_des, qd_des, mode = list(out.q_des), list(out.qd_des), "guiding"
    return reply(JointSetpoint, epoch, f, dt, source_time=f.time, q_des=q_des, qd_des=qd_des, mode=mode)
