"""Replay node: PlantState at each chain tick -> JointSetpoint from a joint trajectory (``--trajectory T.json``).

Each chain tick j is answered with the trajectory where the arm should be one chain period
later (the setpoint's ``time``), mode ``replay`` while it moves and ``hold`` before and after;
the position controller lets such setpoints win over hand guiding
(:class:`~services.position.core.SetpointArbiter`) and extrapolates them along ``qd_des``
between ticks, so it follows the trajectory alone.
"""

from __future__ import annotations

from contracts import JointSetpoint
from services.common.config import ConfigError
from services.replay.core import Trajectory
from services.runtime.node import Node
from services.runtime.options import ServiceOptions


def serve(node: Node, opts: ServiceOptions) -> None:
    """Answer every chain tick with the trajectory's setpoint until shut down."""
    if not opts.trajectory:
        raise ConfigError("replay: --trajectory FILE is required")
    traj = Trajectory.load(opts.trajectory)
    period = node.deploy.deploy.rates.chain_period
    state = node.input("plant/state/chain")
    first: bool | None = True  # None: stopped
    while node.running:
        st = node.next(state, 0.1, latest=node.realtime)
        if st is None:
            continue
        if node.new_runs:  # the plant restarted mid-replay: the arm is not where the trajectory is
            if first is not None:
                node.event("fault", seq=st.seq, t=st.time, detail="the plant restarted: replay stopped")
                first = None
            continue
        if first:
            first = False
            if st.time > traj.t0:
                node.log(f"joined at plant time {st.time:.3f} s, after the trajectory began ({traj.t0:.3f} s)")
        t = st.time + period
        q, qd, moving = traj.sample(t, opts.speed)
        node.publish(
            "setpoint",
            JointSetpoint(
                seq=st.seq,
                time=t,
                source_time=st.time,
                q_des=list(q),
                qd_des=list(qd),
                mode="replay" if moving else "hold",
            ),
        )
