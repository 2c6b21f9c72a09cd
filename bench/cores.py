"""Cost per call of each control core and of all four in one 1 kHz cycle.

Prints median and p99 [us] and writes them into docs/benchmarks.md. Run: ``python -m bench.cores``.
"""

from __future__ import annotations

import argparse
import math

from bench._readme import percentiles_us, time_calls, update_readme
from leadthrough.gains import make_cores
from services.impedance.core import ImpedanceInput
from services.position.core import PositionInput

DT = 0.001


def main() -> None:
    """Measure and report."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("-n", type=int, default=20000, help="calls per measurement")
    ap.add_argument("--no-readme", action="store_true", help="print only")
    args = ap.parse_args()
    c = make_cores()

    def q_at(k: int) -> tuple[float, float]:
        return (0.3 + 0.2 * math.sin(k * 1e-3), 1.2 + 0.3 * math.cos(k * 1e-3))

    def sensor(k: int) -> object:
        return c.sensor.step((3.0 + 0.01 * (k % 7), -1.0), q_at(k), DT)

    def supervisor(k: int) -> object:
        return c.supervisor.step(q_at(k))

    def impedance(k: int) -> object:
        t = k * DT
        return c.impedance.step(
            ImpedanceInput(
                t=t,
                q=q_at(k),
                force=(5.0, 2.0),
                force_valid=True,
                force_time=t,
                b_c=10.0,
                b_j=(1.0, 2.0),
                damping_time=t,
            ),
            DT,
        )

    def position(k: int) -> object:
        t = k * DT
        return c.position.step(
            PositionInput(t=t, q=q_at(k), q_des=(0.31, 1.19), qd_des=(0.0, 0.0), setpoint_time=t), DT
        )

    def cycle(k: int) -> object:
        t = k * DT
        q = q_at(k)
        f = c.sensor.step((3.0, -1.0), q, DT)
        s = c.supervisor.step(q)
        o = c.impedance.step(
            ImpedanceInput(
                t=t,
                q=q,
                force=f.force,
                force_valid=f.valid,
                force_time=t,
                b_c=s.b_c,
                b_j=(s.b_j[0], s.b_j[1]),
                damping_time=t,
            ),
            DT,
        )
        return c.position.step(PositionInput(t=t, q=q, q_des=o.q_des, qd_des=o.qd_des, setpoint_time=t), DT)

    def bare(k: int) -> object:
        return k + 1

    rows = []
    for name, fn in (("(bare Python call, for scale)", bare),):
        time_calls(fn, 2000)
        med, p99 = percentiles_us(time_calls(fn, args.n))
        rows.append((name, med, p99))
        print(f"{name:22s} median {med:6.2f} us   p99 {p99:6.2f} us")
    for name, fn in (
        ("sensor", sensor),
        ("supervisor", supervisor),
        ("impedance", impedance),
        ("position", position),
        ("all four, one cycle", cycle),
    ):
        time_calls(fn, 2000)  # warm-up
        med, p99 = percentiles_us(time_calls(fn, args.n))
        rows.append((name, med, p99))
        print(f"{name:22s} median {med:6.2f} us   p99 {p99:6.2f} us")
    body = "| core | median [µs] | p99 [µs] |\n| --- | ---: | ---: |\n"
    body += "".join(f"| {n} | {m:.2f} | {p:.2f} |\n" for n, m, p in rows)
    body += f"\nTarget: all four ≤ 30 µs median per 1 kHz cycle ({args.n} calls each, pure Python scalar math)."
    if not args.no_readme:
        update_readme("cores", body)


if __name__ == "__main__":
    main()
