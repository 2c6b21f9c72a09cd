"""Position node: PlantState k + the setpoint for time t_k -> MotorCommand k, at the servo rate.

The servo round trip is plant -> position -> plant; the hand-guiding chain runs beside it at
its own rate. A setpoint says where the arm should be at its ``time`` (one chain period after
the measurement it came from); the node takes the newest setpoint whose time has come, from
the source that drives (:class:`~services.position.core.SetpointArbiter`: a replay wins over
guiding, ``idle`` holds), and follows the smooth 1 kHz reference
:class:`~services.position.core.Reference` reconstructs from it. In lockstep it waits (up to
half the plant's lockstep wait of wall time) for exactly the setpoint due at this cycle, so runs are
deterministic; in realtime it uses what has arrived.

A setpoint older than ``setpoint_timeout`` makes the controller hold the arm; the node says so
with an Event when holding starts and ends, counts the cycles, and tells the plant in each
command (``holding``, ``setpoint_age``) so the recording shows it. When the hand chain goes
silent (a cut link, a stalled service) it brakes the arm instead, says why, and guiding resumes
only after the enabling switch is released and pressed again
(:class:`~services.position.core.GuidingLatch`).
"""

from __future__ import annotations

from contracts import JointSetpoint, MotorCommand, PlantState
from services.position.core import (
    GuidingLatch,
    PositionConfig,
    PositionController,
    PositionInput,
    Reference,
    SetpointArbiter,
)
from services.runtime.node import Input, Node
from services.runtime.options import ServiceOptions

#: Share of the plant's lockstep wait (``timeouts.lockstep_wait``, 2 s) a lockstep cycle waits for
#: its setpoint (then: absent): long enough for a machine that stalls for a second, short enough
#: that the plant, waiting for this cycle's command, does not give up first.
INPUT_WAIT_SHARE = 0.5
REPLAY_HOLDOFF = 0.05  # s of plant time a replay keeps the controller after its last setpoint


def serve(node: Node, opts: ServiceOptions) -> None:
    """Serve until shut down."""
    rates = node.deploy.deploy.rates
    every, period = rates.chain_every, rates.chain_period
    dt = 1.0 / rates.plant
    input_wait = INPUT_WAIT_SHARE * node.deploy.deploy.timeouts.lockstep_wait
    cfg = node.gains("position", PositionConfig)
    node.require_joints("position.joints", len(cfg.joints))
    ctrl = PositionController(cfg, tuple(j.motor.torque_max for j in node.robot.joints))
    ref = Reference(node.dof, blend=period, horizon=cfg.setpoint_timeout)
    arbiter = SetpointArbiter(REPLAY_HOLDOFF)
    latch = GuidingLatch(cfg.link_timeout, cfg.resume_tolerance, cfg.link_max_lag)  # brake on a silent chain
    state = node.input("plant/state/*", keep=4)
    setpoints: Input[JointSetpoint] = node.input(
        "setpoint",
        keep=4,
        prefer=lambda new, old: arbiter.prefer(new.mode, old.mode),
        on_put=lambda sp: arbiter.note(sp.mode, sp.time),
    )
    current: JointSetpoint | None = None  # the setpoint the reference follows
    seen = -1.0  # plant time [s] the current setpoint came (became due here): the heartbeat
    waiting = True  # lockstep: wait for due setpoints (False after a wait timed out, until one comes)
    holding = False
    stale_cycles = guiding_cycles = 0
    runs = node.new_runs
    while node.running:
        st: PlantState | None = node.next(state, 0.1, latest=node.realtime)
        if st is None:
            continue
        if node.new_runs != runs:  # the plant restarted: nothing of the old run drives the arm
            runs, current, waiting, holding = node.new_runs, None, True, False
            ref.reset()
            ctrl.reset()
            arbiter.reset()
            latch = GuidingLatch(cfg.link_timeout, cfg.resume_tolerance, cfg.link_max_lag)  # braked until re-pressed
        due = (st.seq // every - 1) * every  # the tick whose setpoint is due now (time <= t_k)
        t = st.time
        skip = node.realtime or due < 0 or not waiting

        def arrived(due: int = due, t: float = t) -> bool:
            # or a later one came: the due one went by (before a restarted controller subscribed,
            # or while it lagged) and waiting for it would only put it further behind the plant
            newest = setpoints.newest
            return _due(setpoints, due, arbiter, t) is not None or (newest is not None and newest.seq > due)

        if not skip and not node.wait(arrived, input_wait) and node.running and current is not None:
            waiting = False
            node.event("watchdog", seq=st.seq, t=t, detail=f"setpoint {due} missing: holding position")

        def drives(m: JointSetpoint, t: float = t) -> bool:
            return arbiter.admits(m.mode, t)

        sp = setpoints.newest_due(t, drives)
        if sp is not None and (current is None or sp.seq != current.seq or sp.mode != current.mode):
            waiting = True
            if sp.mode == "idle":
                ref.reset()
            else:
                ref.take(st.time, tuple(sp.q_des), tuple(sp.qd_des), sp.time)
            current, seen = sp, t
        c = current
        gate = latch.step(t, st.q, c.mode if c else None, c.source_time if c else -1.0, c.q_des if c else st.q, seen)
        if gate.event:
            node.event("watchdog", seq=st.seq, t=t, detail=gate.event, value=gate.value)
        if not gate.follow:
            ref.reset()
        drive = current is not None and current.mode != "idle" and ref.active
        if drive and current is not None:
            q_des, qd_des = ref.at(st.time)
            sp_time = current.time
        else:
            q_des, qd_des, sp_time = tuple(st.q), (0.0,) * node.dof, -1.0
        enable = not (st.status.estop or st.status.fault or gate.brake)
        out = ctrl.step(
            PositionInput(t=st.time, q=tuple(st.q), q_des=q_des, qd_des=qd_des, setpoint_time=sp_time, enable=enable),
            dt,
        )
        stale = drive and out.holding
        setpoints.stale += stale
        if stale != holding:
            holding = stale
            age = st.time - current.time if current is not None else 0.0
            what = f"setpoints stale (newest {age * 1e3:.0f} ms old): holding the arm" if stale else "setpoints back"
            node.event("watchdog", seq=st.seq, t=st.time, detail=what)
        if st.status.enabling:
            guiding_cycles += 1
            stale_cycles += stale
        age_s = st.time - current.source_time if current is not None and current.mode != "idle" else None
        node.publish(
            "position/command",
            MotorCommand.model_construct(  # built every cycle; the plant validates it on decode
                epoch=node.run.epoch,  # stamped here: Node.publish would copy it to stamp it
                seq=st.seq,
                time=st.time,
                torque=list(out.torque),
                enable=out.enable,
                brake=gate.brake,
                setpoint_age=max(age_s, 0.0) if age_s is not None else None,
                holding=stale or gate.brake,
            ),
        )
        node.extra["stale_setpoint_fraction"] = stale_cycles / guiding_cycles if guiding_cycles else 0.0
        node.extra["setpoint_age_ms"] = (age_s or 0.0) * 1e3


def _due(inp: Input[JointSetpoint], seq: int, arbiter: SetpointArbiter, t: float) -> JointSetpoint | None:
    """The setpoint of tick ``seq`` if it has come from the source that drives at time ``t`` [s]."""
    sp = inp.get(seq)
    return sp if sp is not None and arbiter.admits(sp.mode, t) else None
