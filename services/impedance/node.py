"""Impedance node: ForceSample k + DampingCommand k + PlantState k -> JointSetpoint k.

In lockstep it waits (up to ``INPUT_WAIT`` of wall time) until all three inputs of cycle k are
there, so runs are deterministic; an input still missing is then handled by the core's
staleness rules (zero force and stop; maximum damping). In realtime it computes as soon as
the force sample arrives, with the newest damping command and state.

With the enabling switch released and the setpoint at rest it publishes mode ``idle`` (the
position controller holds the arm) and follows the measured pose, so guiding starts from
wherever the arm is when the switch is pressed again — also after a replay moved it.
"""

from __future__ import annotations

import time

from contracts import DampingCommand, ForceSample, JointSetpoint, PlantState
from services.common.robot import PlanarArm
from services.impedance.core import Impedance, ImpedanceConfig, ImpedanceInput
from services.runtime.node import Node
from services.runtime.options import ServiceOptions

INPUT_WAIT = 0.5  # s of wall time a lockstep cycle waits for a missing input (then: absent)
REST_SPEED = 1e-4  # m/s: below this, a setpoint with the enabling switch released is at rest


def serve(node: Node, opts: ServiceOptions) -> None:
    """Serve until shut down."""
    k = node.keys
    d = node.deploy.deploy
    lockstep = d.mode == "lockstep"
    every = round(d.rates.plant / d.rates.impedance)
    sup_every = round(d.rates.plant / d.rates.supervisor)
    dt = every / d.rates.plant
    cfg = node.gains("impedance", ImpedanceConfig)
    if not opts.supervisor:  # the baseline: conventional impedance control
        cfg = cfg.baseline()
    imp = Impedance.for_arm(cfg, PlanarArm(node.robot))
    for key, model in ((k.force, ForceSample), (k.damping, DampingCommand), (k.plant_state, PlantState)):
        node.subscribe(key, model)
    forces: dict[int, ForceSample] = {}
    damping: dict[int, DampingCommand] = {}
    states: dict[int, PlantState] = {}
    since: dict[int, float] = {}  # wall time each pending cycle's force arrived
    damping_absent = False  # a lockstep wait for damping timed out: do not wait until it returns
    while node.running:
        item = node.next(0.005 if forces else 0.1)
        if item is not None:
            msg = item[1]
            if isinstance(msg, ForceSample) and msg.seq % every == 0:
                forces[msg.seq] = msg
                since[msg.seq] = time.monotonic()
            elif isinstance(msg, DampingCommand):
                damping[msg.seq] = msg
                damping_absent = False
            elif isinstance(msg, PlantState):
                states[msg.seq] = msg
        for c in sorted(forces):
            d_seq = c - c % sup_every
            ready = c in states and (d_seq in damping or damping_absent)
            if lockstep and not ready:
                if time.monotonic() - since[c] < INPUT_WAIT:
                    break
                if d_seq not in damping and not damping_absent:
                    damping_absent = True
                    node.event("watchdog", seq=c, t=forces[c].time, detail=f"damping {d_seq} missing: stopping")
            f = forces.pop(c)
            del since[c]
            st = states.get(c) or (states[max(states)] if states else None)
            dc = damping.get(d_seq) or (None if lockstep or not damping else damping[max(damping)])
            if st is None:
                continue
            out = imp.step(
                ImpedanceInput(
                    t=f.time,
                    q=(st.q[0], st.q[1]),
                    force=f.force,
                    force_valid=f.valid and not f.taring,
                    force_time=f.time,
                    b_c=dc.b_c if dc else 0.0,
                    b_j=(dc.b_j[0], dc.b_j[1]) if dc else (0.0, 0.0),
                    damping_time=dc.time if dc else -1.0,
                    engaged=st.status.enabled and not st.status.brake,
                    enabling=st.status.enabling,
                ),
                dt,
            )
            idle = not st.status.enabling and abs(out.v_des[0]) + abs(out.v_des[1]) < REST_SPEED
            if idle:  # nothing to drive: the next guiding starts from the measured pose
                imp.reset()
            node.publish(
                k.setpoint,
                JointSetpoint(
                    seq=c,
                    time=f.time,
                    q_des=list(st.q) if idle else list(out.q_des),
                    qd_des=[0.0, 0.0] if idle else list(out.qd_des),
                    mode="idle" if idle else "guiding",
                ),
            )
            horizon = c - 8 * max(every, sup_every)
            for store in (damping, states):
                for s in [s for s in store if s < horizon]:
                    del store[s]
