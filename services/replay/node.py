"""Replay node: PlantState k -> JointSetpoint k from a joint trajectory (``--trajectory T.json``).

Each PlantState k is answered with JointSetpoint k, mode ``replay`` while the trajectory moves
and ``hold`` before and after it; the position controller lets such setpoints win over hand
guiding (:class:`~services.position.core.SetpointArbiter`), so it follows the trajectory alone.
The position controller uses setpoint k at cycle ``k + D`` (``setpoint_delay_cycles``), so
setpoint k carries the trajectory at ``t_k + D * dt``: the arm is asked to be at q(t) at plant
time t.
"""

from __future__ import annotations

from contracts import JointSetpoint, PlantState
from services.common.config import ConfigError
from services.replay.core import Trajectory
from services.runtime.node import Node
from services.runtime.options import ServiceOptions


def serve(node: Node, opts: ServiceOptions) -> None:
    """Answer every PlantState with the trajectory's setpoint until shut down."""
    if not opts.trajectory:
        raise ConfigError("replay: --trajectory FILE is required")
    traj = Trajectory.load(opts.trajectory)
    d = node.deploy.deploy
    lead = d.setpoint_delay_cycles / d.rates.plant  # s: the pipeline delay to the position controller
    node.subscribe(node.keys.plant_state, PlantState)
    first = True
    while node.running:
        item = node.next(0.1)
        if item is None or not isinstance(item[1], PlantState):
            continue
        st = item[1]
        if first:
            first = False
            if st.time > traj.t0:
                node.log(f"joined at plant time {st.time:.3f} s, after the trajectory began ({traj.t0:.3f} s)")
        q, qd, moving = traj.sample(st.time + lead, opts.speed)
        node.publish(
            node.keys.setpoint,
            JointSetpoint(
                seq=st.seq, time=st.time, q_des=list(q), qd_des=list(qd), mode="replay" if moving else "hold"
            ),
        )
