"""Scripted hand-guiding run of the four cores, with an ideal plant (q follows q_des).

A quick look at the control laws without Zenoh or the FMU: a scripted operator force pushes
the tool towards the stretched-arm singularity, then swings joint 1 towards its end; the
run prints the supervisors' zone events and what the safety layer did.
"""

from __future__ import annotations

import math

from leadthrough.gains import make_cores
from services.common.robot import fk2
from services.impedance.core import ImpedanceInput
from services.position.core import PositionInput

DT = 0.001


def run_guide(seconds: float = 4.0, supervisor: bool = True) -> int:
    """Run the scripted guiding for ``seconds`` of simulated time; print a summary; return 0."""
    c = make_cores()
    if not supervisor:
        c = make_cores(gains=c.gains.baseline())
    l1, l2 = c.arm.lengths[0], c.arm.lengths[1]
    q = (0.0, math.radians(60.0))
    n = int(seconds / DT)
    min_kappa, max_q1 = 1.0, 0.0
    print(f"scripted guiding, {seconds:.1f} s, supervisor {'on' if supervisor else 'off'} (ideal plant)")
    for k in range(n):
        t = k * DT
        x, y = fk2(q[0], q[1], l1, l2)
        r = math.hypot(x, y)
        if t < seconds / 2:  # push outward, towards the stretched arm
            f = (30.0 * x / r, 30.0 * y / r)
        else:  # push tangentially, swinging joint 1 towards +110 deg
            f = (-30.0 * y / r, 30.0 * x / r)
        s = c.supervisor.step(q)
        for e in s.events:
            what = "entered" if e.entered else "left"
            print(f"  t={t:6.3f} s  {e.zone:11s} zone {what}  (value {e.value:.3f})")
        o = c.impedance.step(
            ImpedanceInput(
                t=t, q=q, force=f, force_valid=True, force_time=t, b_c=s.b_c, b_j=(s.b_j[0], s.b_j[1]), damping_time=t
            ),
            DT,
        )
        c.position.step(PositionInput(t=t, q=q, q_des=o.q_des, qd_des=o.qd_des, setpoint_time=t), DT)
        q = o.q_des
        min_kappa = min(min_kappa, s.kappa)
        max_q1 = max(max_q1, abs(q[0]))
    print(
        f"min kappa {min_kappa:.4f}, max |q1| {math.degrees(max_q1):.1f} deg, final q "
        f"({math.degrees(q[0]):.1f}, {math.degrees(q[1]):.1f}) deg"
    )
    return 0
