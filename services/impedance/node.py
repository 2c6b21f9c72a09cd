"""Impedance node: ForceSample k + DampingCommand k + PlantState k -> JointSetpoint k.

In lockstep it waits (up to ``INPUT_WAIT`` of wall time) until all three inputs of cycle k are
there, so runs are deterministic; an input still missing is then handled by the core's
staleness rules (zero force and stop; maximum damping). In realtime it computes as soon as
the force sample arrives, with the newest damping command and state.

A setpoint with mode 'replay' or 'hold' from another publisher (``leadthrough replay``, the
position-tracking experiment) disengages the impedance loop: it publishes nothing while such
setpoints keep coming (up to ``REPLAY_HOLDOFF`` of plant time after the last one) and then
starts again from the measured pose.
"""

from __future__ import annotations

import time

from contracts import DampingCommand, ForceSample, JointSetpoint, PlantState
from services.common.gains import make_impedance
from services.common.robot import PlanarArm
from services.impedance.core import ImpedanceInput
from services.options import RunOptions
from services.runtime import Node

INPUT_WAIT = 0.5  # s of wall time a lockstep cycle waits for a missing input (then: absent)
REPLAY_HOLDOFF = 0.05  # s of plant time the loop stays disengaged after a replay setpoint


def run(node: Node, opts: RunOptions) -> None:
    """Serve until shut down."""
    k = node.keys
    d = node.deploy.deploy
    lockstep = d.mode == "lockstep"
    every = round(d.rates.plant / d.rates.impedance)
    sup_every = round(d.rates.plant / d.rates.supervisor)
    dt = every / d.rates.plant
    gains = node.gains
    if not opts.supervisor:  # the baseline: conventional impedance control
        safety = gains.impedance.safety.model_copy(update={"enabled": False})
        gains = gains.model_copy(
            update={"impedance": gains.impedance.model_copy(update={"supervisor_enabled": False, "safety": safety})}
        )
    imp = make_impedance(PlanarArm(node.robot), gains)
    for key, model in ((k.force, ForceSample), (k.damping, DampingCommand), (k.plant_state, PlantState)):
        node.subscribe(key, model)
    node.subscribe(k.setpoint, JointSetpoint)  # to notice a replay driving the position controller
    node.watch_alive("replay")  # a replay process is up: it drives the position controller
    replay_until = -1.0  # plant time [s] until which a replay has the position controller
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
            elif isinstance(msg, JointSetpoint) and msg.mode != "guiding":
                replay_until = max(replay_until, msg.time + REPLAY_HOLDOFF)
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
            if f.time <= replay_until or node.peer_alive(
                "replay"
            ):  # disengaged: the next guiding starts from the measured pose
                imp.reset()
            else:
                node.publish(
                    k.setpoint, JointSetpoint(seq=c, time=f.time, q_des=list(out.q_des), qd_des=list(out.qd_des))
                )
            horizon = c - 8 * max(every, sup_every)
            for store in (damping, states):
                for s in [s for s in store if s < horizon]:
                    del store[s]
