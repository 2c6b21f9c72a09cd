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

The setpoint is built from the core's output without validating it again (``contracts.built``,
with the run's epoch, so publishing copies nothing): the core bounds every figure (angles,
speeds), and the position controller validates the message on decode.
"""

from __future__ import annotations

import time

from contracts import DampingCommand, ForceSample, JointSetpoint, built
from services.common.limits import ServoGainsView, limits_for
from services.common.robot import PlanarArm
from services.impedance.core import Impedance, ImpedanceConfig, ImpedanceInput, pendant_law
from services.runtime.node import Node
from services.runtime.options import ServiceOptions

REST_SPEED = 1e-4  # m/s: below this, a setpoint with the enabling switch released is at rest
BACKLOG_AGE = 0.1  # s: a force sample this old by the node's clock is a stall's backlog: passed over


def serve(node: Node, opts: ServiceOptions) -> None:
    """Serve until shut down."""
    dt = node.deploy.deploy.rates.chain_period
    wait = node.deploy.deploy.timeouts.chain_wait  # s of wall time a lockstep tick waits for its damping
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
    arm = PlanarArm(node.robot)
    limits = limits_for(node.robot, node.gains("position", ServoGainsView).joints, d.rates.plant, law.safety)
    imp = Impedance.for_arm(cfg, arm, limits)
    supervised = opts.supervisor
    simulated = node.deploy.deploy.plant == "fmu"
    refused = False
    node.extra["supervised"] = float(supervised)
    modes = node.input("pendant/supervisor", keep=2)
    force = node.input("sensor/force")
    damping = node.input("supervisor/damping")
    damping_absent = False  # a lockstep wait timed out: do not wait again until commands return
    runs = node.new_runs
    while node.running:
        f: ForceSample | None = node.next(force, 0.1, latest=node.realtime)
        if f is None:
            continue
        if node.new_runs != runs:  # the plant restarted: start again from the measured pose
            runs, damping_absent = node.new_runs, False
            imp.reset()
        # staleness on this node's own clock, never on a message's claim: in realtime the
        # sample's time plus how long it has waited here since it arrived; in lockstep the
        # clock is the messages. A sample far behind the run's clock (a stall's backlog) is
        # passed over, not replayed.
        now = f.time
        if node.realtime:
            wall = time.monotonic()
            now += max(0.0, wall - (force.arrived(f.seq) or wall))
            if node.clock() - f.time > BACKLOG_AGE:
                force.skipped += 1
                continue
        seq = f.seq
        if not node.realtime and not damping_absent and not node.wait(lambda: damping.get(seq) is not None, wait):  # noqa: B023 - called within this iteration
            damping_absent = node.running
            if damping_absent:
                node.event("watchdog", seq=seq, t=f.time, detail=f"damping {seq} missing: fallback damping")
        dc: DampingCommand | None = damping.get(f.seq) if not node.realtime else damping.newest
        if dc is not None:
            damping_absent = False
        out = imp.step(
            ImpedanceInput(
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
            ),
            dt,
        )
        force.stale += out.force_stale
        damping.stale += out.damping_stale
        idle = not f.enabling and abs(out.v_des[0]) + abs(out.v_des[1]) < REST_SPEED
        if idle:  # nothing to drive: the next guiding starts from the measured pose
            imp.reset()
            want = modes.newest
            asked = pendant_law(law, want.supervised, simulated) if want is not None else None
            if want is not None and want.supervised != supervised and asked is None and not refused:
                refused = True
                node.event("invalid_input", seq=f.seq, t=f.time, detail="baseline refused: only with the FMU plant")
            elif want is not None and want.supervised != supervised and asked is not None:
                supervised = want.supervised
                imp = Impedance.for_arm(asked, arm, limits)
                node.extra["supervised"] = float(supervised)
                what = "supervised" if supervised else "baseline: conventional impedance control, safety layer off"
                node.event("started", seq=f.seq, t=f.time, detail=f"impedance law: {what} (pendant)")
        node.publish(
            "setpoint",
            built(
                JointSetpoint,
                epoch=node.run.epoch,
                seq=f.seq,
                time=f.time + dt,
                source_time=f.time,
                q_des=list(f.q) if idle else list(out.q_des),
                qd_des=[0.0, 0.0] if idle else list(out.qd_des),
                mode="idle" if idle else "guiding",
            ),
        )
