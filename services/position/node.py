"""Position node: PlantState k + JointSetpoint (k - D) -> MotorCommand k.

The servo round trip is plant -> position -> plant; the hand-guiding chain runs pipelined
beside it, so cycle k uses the setpoint computed from state k - D (D = the deploy file's
``setpoint_delay_cycles``). Who drives is decided by the setpoint's mode
(:class:`~services.position.core.SetpointArbiter`): a replay wins over guiding, ``idle`` holds.
In lockstep the node waits (up to ``INPUT_WAIT`` of wall time) for exactly the setpoint of that
cycle from the source that drives, so runs are deterministic; if it does not come, the core's
stale rule holds the measured position and the node stops waiting until setpoints return. In
realtime it uses the newest setpoint it has.
"""

from __future__ import annotations

import time

from contracts import JointSetpoint, MotorCommand, PlantState
from services.position.core import PositionConfig, PositionController, PositionInput, SetpointArbiter
from services.runtime.node import Node
from services.runtime.options import ServiceOptions

INPUT_WAIT = 0.5  # s of wall time a lockstep cycle waits for its setpoint (then: absent)
REPLAY_HOLDOFF = 0.05  # s of plant time a replay keeps the controller after its last setpoint


def serve(node: Node, opts: ServiceOptions) -> None:
    """Serve until shut down."""
    k = node.keys
    d = node.deploy.deploy
    lockstep = d.mode == "lockstep"
    delay = d.setpoint_delay_cycles
    imp_every = round(d.rates.plant / d.rates.impedance)
    dt = 1.0 / d.rates.position
    cfg = node.gains("position", PositionConfig)
    node.require_joints("position.joints", len(cfg.joints))
    ctrl = PositionController(cfg, tuple(j.motor.torque_max for j in node.robot.joints))
    arbiter = SetpointArbiter(REPLAY_HOLDOFF)
    node.subscribe(k.plant_state, PlantState)
    node.subscribe(k.setpoint, JointSetpoint)
    setpoints: dict[int, JointSetpoint] = {}
    latest: JointSetpoint | None = None
    waiting_for_setpoints = True  # False after a wait timed out, until a setpoint arrives again
    state: PlantState | None = None
    state_since = 0.0
    while node.running:
        item = node.next(0.005 if state is not None else 0.1)
        if item is not None:
            msg = item[1]
            if isinstance(msg, JointSetpoint):
                arbiter.note(msg.mode, msg.time)
                old = setpoints.get(msg.seq)
                if old is None or arbiter.prefer(msg.mode, old.mode):
                    setpoints[msg.seq] = msg
                if latest is None or msg.seq > latest.seq or (msg.seq == latest.seq and msg is setpoints[msg.seq]):
                    latest = setpoints[msg.seq]
                waiting_for_setpoints = True
            elif isinstance(msg, PlantState):
                state, state_since = msg, time.monotonic()
        if state is None:
            continue
        want = state.seq - delay
        want -= want % imp_every
        sp = setpoints.get(want) if lockstep else latest
        if sp is not None and not arbiter.admits(sp.mode, state.time):
            sp = None  # a replay drives: wait for its setpoint
        if lockstep and sp is None and want >= 0 and waiting_for_setpoints and latest is not None:
            if time.monotonic() - state_since < INPUT_WAIT:
                continue
            waiting_for_setpoints = False
            node.event("watchdog", seq=state.seq, t=state.time, detail=f"setpoint {want} missing: holding position")
        if sp is None and lockstep and latest is not None and latest.seq < want:
            sp = latest  # older than wanted: the core's stale rule decides
        drive = sp is not None and sp.mode != "idle"
        enable = not (state.status.estop or state.status.fault)
        out = ctrl.step(
            PositionInput(
                t=state.time,
                q=tuple(state.q),
                q_des=tuple(sp.q_des) if sp and drive else tuple(state.q),
                qd_des=tuple(sp.qd_des) if sp and drive else (0.0,) * len(state.q),
                setpoint_time=sp.time if sp and drive else -1.0,
                enable=enable,
            ),
            dt,
        )
        node.publish(
            k.command, MotorCommand(seq=state.seq, time=state.time, torque=list(out.torque), enable=out.enable)
        )
        state = None
        for s in [s for s in setpoints if s < want - 8 * imp_every]:
            del setpoints[s]
