"""Replay process: plays a joint trajectory through the position controller alone.

``python -m services.experiments.replay_node --deploy F --host H --trajectory T.json [--speed S]``

Each PlantState k is answered with JointSetpoint k, mode ``replay`` while the trajectory moves
and ``hold`` before and after it. Any such setpoint disengages the impedance loop (see
:mod:`services.impedance.node`), so the position controller follows the trajectory alone. The
position controller uses setpoint k at cycle ``k + D`` (``setpoint_delay_cycles``), so setpoint k
carries the trajectory at ``t_k + D * dt``: the arm is asked to be at q(t) at plant time t.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from contracts import JointSetpoint, PlantState
from services.common.deploy import load_deploy
from services.experiments.trajectory import Trajectory
from services.run import set_priority
from services.runtime import Node, Shutdown


def serve(node: Node, traj: Trajectory, speed: float) -> None:
    """Answer every PlantState with the trajectory's setpoint until shut down."""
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
        q, qd, moving = traj.sample(st.time + lead, speed)
        node.publish(
            node.keys.setpoint,
            JointSetpoint(
                seq=st.seq, time=st.time, q_des=list(q), qd_des=list(qd), mode="replay" if moving else "hold"
            ),
        )


def main(argv: Sequence[str] | None = None) -> int:
    """Parse arguments and serve."""
    p = argparse.ArgumentParser(prog="python -m services.experiments.replay_node", description=__doc__)
    p.add_argument("--deploy", required=True)
    p.add_argument("--host", required=True)
    p.add_argument("--trajectory", required=True, help="JSON trajectory (services.experiments.trajectory)")
    p.add_argument("--speed", type=float, default=1.0, help="playback speed factor")
    a = p.parse_args(argv)
    if not a.speed > 0:
        p.error("--speed must be positive")
    traj = Trajectory.load(a.trajectory)
    deploy = load_deploy(a.deploy)
    set_priority("replay", deploy.deploy.priority_of("position"))  # it drives the servo in place of impedance
    try:
        with Node("replay", deploy, a.host) as node:
            serve(node, traj, a.speed)
    except Shutdown:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
