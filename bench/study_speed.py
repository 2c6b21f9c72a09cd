"""CPU cost of the in-process study runs, and hashes that say whether an optimisation changed a result.

Runs ``run_one(draw(0, i), strategy)`` for the first 12 operators under the strategies baseline,
paper, predictive and repulsive (3 rounds), and prints the CPU time [ms] per run and [us] per
1 ms plant step (median over the rounds, and from each run's fastest round), plus these SHA-256
hashes:

* ``outcomes``: the JSON (sorted keys) of every outcome's result fields (:data:`HASHED_FIELDS`);
* ``trace``: every plant step of those runs, bit for bit: the step length, the inputs the FMU
  got and the outputs it gave (one extra, untimed pass with ``ScaraFMU.drive`` wrapped, or
  ``ScaraFMU.step`` where the wrapper has no ``drive``);
* ``closed_loop``: the per-step joint angles and torques of :class:`ClosedLoop` runs of a hand
  guiding the arm (the plain loop, the loop with a servo delay, the loop with the link
  watchdog) and one where the hand pushes the arm into a safety stop;
* ``plant_node``: the plant node's cycle (safety monitor, then :class:`FmuPlant`) driven by a
  position controller, with a push that stops the arm and a release.

Run: ``python -m bench.study_speed`` (``--rounds``, ``--runs``).
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import json
import math
import statistics
import struct
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

STRATEGIES = ("baseline", "paper", "predictive", "repulsive")
#: The result fields hashed (the outcome's other fields describe the operator, not the result).
HASHED_FIELDS = (
    "index",
    "strategy",
    "crossed",
    "crossed_kappa",
    "crossed_joint",
    "end_stop",
    "peak_force",
    "min_kappa",
    "max_abs_deg",
    "reacted",
    "time",
    "unprompted",
    "below_kappa_min",
    "safety_stops",
    "to_end_deg",
)


def _import(name: str, tries: int = 10, wait: float = 5.0) -> Any:
    """Import ``name``, retrying while another edit leaves it broken for a moment."""
    for k in range(tries):
        try:
            return importlib.import_module(name)
        except Exception:  # a half-edited module raises anything
            if k == tries - 1:
                raise
            time.sleep(wait)
    raise AssertionError("unreachable")


class _Hasher:
    """SHA-256 of floats (their 8 bytes) and flags."""

    def __init__(self) -> None:
        self.h = hashlib.sha256()

    def floats(self, *xs: float) -> None:
        self.h.update(struct.pack(f"<{len(xs)}d", *xs))

    def flags(self, *bs: bool) -> None:
        self.h.update(bytes(int(b) for b in bs))

    def hexdigest(self) -> str:
        return self.h.hexdigest()


@contextmanager
def _traced(h: _Hasher) -> Iterator[None]:
    """Hash every plant step (step length, inputs, outputs) while inside: ``ScaraFMU.drive``
    where the wrapper has it (its ``step`` goes through it), else ``ScaraFMU.step``."""
    cls = importlib.import_module("plant_fmu.plant").ScaraFMU
    name = "drive" if hasattr(cls, "drive") else "step"
    original = getattr(cls, name)

    def record(dt: float, torque: Any, enable: bool, brake: bool, hand: Any, o: Any) -> None:
        h.floats(dt, *torque, *hand.hand_anchor, *hand.hand_velocity)
        h.flags(enable, brake, hand.hand_engaged, *o.end_stop, o.brake_engaged)
        h.floats(o.t, *o.q, *o.q_true, *o.qd, *o.force_sensor, *o.ee, *o.contact_force, *o.torque_applied)

    def step(self: Any, dt: float, inp: Any) -> Any:
        o = original(self, dt, inp)
        record(dt, inp.torque, inp.enable, inp.brake, inp, o)
        return o

    def drive(self: Any, dt: float, torque: Any, enable: bool, brake: bool, hand: Any) -> Any:
        o = original(self, dt, torque, enable, brake, hand)
        record(dt, torque, enable, brake, hand, o)
        return o

    setattr(cls, name, drive if name == "drive" else step)
    try:
        yield
    finally:
        setattr(cls, name, original)


def study_runs(runs: int) -> tuple[list[dict[str, Any]], list[float], int]:
    """One pass over the operators and strategies: hashed outcome fields, CPU [s] per run, plant steps."""
    sim = _import("leadthrough.study.simulate")
    sampling = _import("leadthrough.study.sampling")
    rate = float(sim.loop_timing()["rate"])
    outcomes: list[dict[str, Any]] = []
    cpu: list[float] = []
    steps = 0
    for st in STRATEGIES:
        for i in range(runs):
            s = sampling.draw(0, i)
            t0 = time.process_time()
            o = sim.run_one(s, st)
            cpu.append(time.process_time() - t0)
            d = o.to_dict()
            outcomes.append({k: d[k] for k in HASHED_FIELDS})
            steps += round(d["time"] * rate)
    return outcomes, cpu, steps


def _guided(cl: Any, h: _Hasher, n: int, speed: float, heading: float) -> None:
    """Tare, grip and let the hand move ``n`` plant steps at ``speed`` [m/s] along ``heading`` [rad]."""
    fmu_plant = importlib.import_module("plant_fmu.plant")
    cl.tare()
    cl.grip()
    a0 = cl.hand.hand_anchor
    v = (speed * math.cos(heading), speed * math.sin(heading))
    for k in range(n):
        tau = k * cl.dt
        cl.hand = fmu_plant.PlantInputs(
            hand_anchor=(a0[0] + v[0] * tau, a0[1] + v[1] * tau), hand_velocity=v, hand_engaged=True
        )
        cl.step()
        h.floats(*cl.out.q, *cl.out.torque_applied)
        h.flags(cl.monitor is not None and cl.monitor.stopped)
    for t, ev in cl.safety_events:
        h.floats(t)
        h.h.update(ev.encode())


def closed_loop_hash() -> str:
    """The per-step angles and torques of the :class:`ClosedLoop` runs (module docstring)."""
    cl_mod = _import("leadthrough.stability.closed_loop")
    gains_mod = importlib.import_module("leadthrough.gains")
    robot = importlib.import_module("services.common.robot").load_robot()
    gains = gains_mod.load_gains()
    h = _Hasher()
    q0 = (0.2, 1.4)
    cases: list[tuple[dict[str, Any], float, float]] = [
        ({}, 0.1, 0.5),
        ({"servo_delay": 0.0004}, 0.1, 2.0),
        ({"watchdog": True}, 0.12, -1.0),
        ({}, 0.3, math.atan2(math.sin(0.2), math.cos(0.2))),  # out along the arm: the singularity, a stop
    ]
    for kw, speed, heading in cases:
        with cl_mod.ClosedLoop(robot, gains, q0, seed=3, **kw) as cl:
            _guided(cl, h, 1500, speed, heading)
            h.floats(*(x for q in cl.log.r for x in q))
    return h.hexdigest()


def plant_node_hash() -> str:
    """The plant node's cycle: monitor, then the FMU plant, with a PID servo holding a pose while
    the hand pushes the arm into a stop, lets go and grips again (module docstring)."""
    robot = importlib.import_module("services.common.robot").load_robot()
    gains_mod = importlib.import_module("leadthrough.gains")
    gains = gains_mod.load_gains()
    fmu = importlib.import_module("services.plant.fmu")
    iface = importlib.import_module("services.plant.interface")
    safety = importlib.import_module("services.plant.safety")
    watchdog = importlib.import_module("services.plant.watchdog")
    pos = importlib.import_module("services.position.core")
    dt = 0.001
    limits = gains_mod.safety_limits(robot, gains, 1.0 / dt)
    mon = safety.SafetyMonitor.for_robot(limits, robot)
    ctl = pos.PositionController(gains.position, tuple(j.motor.torque_max for j in robot.joints))
    plant = fmu.FmuPlant(robot, dt, seed=5, q0=(0.3, 0.4))
    h = _Hasher()
    try:
        rd = plant.reading()
        target = (0.3, 0.4)
        for k in range(3000):
            t = k * dt
            # the hand pulls harder and harder (to beyond what the servo holds), lets go, grips again
            push = 0.0 if 1200 <= k < 1500 else min(k * 4e-4, 1.0)
            x = (rd.ee[0] + push * 0.2, rd.ee[1] - push * 0.1) if rd.ee is not None else (0.0, 0.0)
            hand = iface.HandInput(x, (0.0, 0.0), not (1200 <= k < 1500))
            out = ctl.step(pos.PositionInput(t, rd.q, target, (0.0, 0.0), t, enable=not mon.stopped), dt)
            act = watchdog.Actuation(out.torque, out.enable, False)
            v = mon.step(rd.q, rd.qd, rd.force_raw, hand.engaged, act)
            rd = plant.step(v.act, hand)
            h.floats(*rd.q, *rd.qd, *rd.force_raw, *v.act.torque)
            h.flags(v.stopped, v.act.enable, v.act.brake)
            h.h.update(v.event.encode())
    finally:
        plant.close()
    return h.hexdigest()


def _sha(obj: object) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()


def main() -> None:
    """Measure and print."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--runs", type=int, default=12, help="operators per strategy")
    ap.add_argument("--no-hash", action="store_true", help="timing only")
    args = ap.parse_args()
    per_run: list[float] = []
    per_step: list[float] = []
    fastest: list[float] = []  # each run's least CPU time over the rounds [s]
    first: list[dict[str, Any]] | None = None
    steps = 0
    for r in range(args.rounds):
        outcomes, cpu, steps = study_runs(args.runs)
        if first is None:
            first = outcomes
        elif outcomes != first:
            raise SystemExit(f"round {r}: the outcomes differ from round 0 (not deterministic)")
        fastest = cpu if not fastest else [min(a, b) for a, b in zip(fastest, cpu, strict=True)]
        per_run.append(sum(cpu) / len(cpu))
        per_step.append(sum(cpu) / steps)
        print(f"round {r}: {per_run[-1] * 1e3:.2f} ms CPU per run, {per_step[-1] * 1e6:.2f} us per plant step")
    print(f"median: {statistics.median(per_run) * 1e3:.2f} ms per run, {statistics.median(per_step) * 1e6:.2f} us/step")
    # on a shared machine another process's load only ever adds: each run's fastest round is
    # the steadier figure
    print(f"fastest: {sum(fastest) / steps * 1e6:.2f} us/step (each run's fastest round)")
    if args.no_hash:
        return
    assert first is not None
    crossed = sum(o["crossed"] for o in first)
    stops = sum(o["safety_stops"] for o in first)
    print(f"runs: {len(first)}, crossed: {crossed}, safety stops: {stops}")
    print(f"outcomes    {_sha(first)}")
    h = _Hasher()
    with _traced(h):
        again, _, _ = study_runs(args.runs)
    if again != first:
        raise SystemExit("the traced pass gave other outcomes")
    hashes: dict[str, Callable[[], str]] = {
        "trace": h.hexdigest,
        "closed_loop": closed_loop_hash,
        "plant_node": plant_node_hash,
    }
    for name, fn in hashes.items():
        print(f"{name:<11} {fn()}")


if __name__ == "__main__":
    main()
