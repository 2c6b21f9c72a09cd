"""Cost of one ScaraPlant co-simulation step from Python: set inputs + doStep(1 ms) + get outputs.

Four ways to make the same FMI calls, measured in one run, interleaved in rounds (each on its
own instance of build/ScaraPlant.fmu, hand engaged, torques changing every step):

- ``ScaraFMU.step``: the wrapper (inputs from a PlantInputs, outputs as a PlantOutputs);
- fmpy raw: fmpy's low-level ``fmi3*`` methods with preallocated ctypes arrays (no Python objects);
- bare ctypes: the same five calls on argtype-less function pointers (the floor for a Python caller);
- fmpy high level: ``FMU3Slave.setFloat64/.../getBoolean`` with Python lists.

Plus the C model alone: one doStep(1 s) divided by 1000. Prints median and p99 [us] and writes
them into docs/benchmarks.md. Run: ``python -m bench.fmu_step``.
"""

from __future__ import annotations

import argparse
import ctypes
import math
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from bench._readme import percentiles_us, update_readme
from plant_fmu.build import build_fmu
from plant_fmu.plant import (
    VR_INPUTS_BOOL,
    VR_INPUTS_F64,
    VR_OUTPUTS_BOOL,
    VR_OUTPUTS_F64,
    PlantInputs,
    ScaraFMU,
    robot_parameters,
)
from services.common.robot import RobotConfig, load_robot

DT = 1e-3
Q0 = (0.3, 1.2)
ANCHOR = (0.43, 0.42)  # near the tool point at Q0


def _inputs(k: int) -> tuple[float, ...]:
    """Float64 inputs at step k: torques (N*m), hand anchor (m), hand velocity (m/s)."""
    return (2.0 * math.sin(k * 1e-2), -1.0 + 0.5 * math.cos(k * 1e-2), ANCHOR[0], ANCHOR[1], 0.0, 0.0)


class _Slave:
    """A plain fmpy FMU3Slave of the FMU, parameters from the robot (for the fmpy paths)."""

    def __init__(self, fmu_path: Path, robot: RobotConfig) -> None:
        from fmpy import extract, read_model_description
        from fmpy.fmi3 import FMU3Slave

        md = read_model_description(str(fmu_path))
        self.tmp = tempfile.mkdtemp(prefix="scaraplant-bench-")
        extract(str(fmu_path), unzipdir=self.tmp)
        self.fmu: Any = FMU3Slave(guid=md.guid, unzipDirectory=self.tmp, modelIdentifier="ScaraPlant")
        self.fmu.instantiate()
        vars_ = {v.name: v for v in md.modelVariables}
        for name, value in {**robot_parameters(robot), "q1_start": Q0[0], "q2_start": Q0[1]}.items():
            v = vars_[name]
            setter = self.fmu.setFloat64 if v.type == "Float64" else self.fmu.setInt32
            setter([v.valueReference], [value])
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.t = 0.0

    def close(self) -> None:
        self.fmu.freeInstance()
        shutil.rmtree(self.tmp, ignore_errors=True)


def _fmpy_raw(s: _Slave) -> Callable[[int], object]:
    from fmpy.fmi3 import fmi3Boolean, fmi3Float64, fmi3ValueReference

    fmu = s.fmu
    inst = fmu.component
    vr_in_f = (fmi3ValueReference * 6)(*VR_INPUTS_F64)
    vr_in_b = (fmi3ValueReference * 3)(*VR_INPUTS_BOOL)
    vr_out_f = (fmi3ValueReference * 15)(*VR_OUTPUTS_F64)
    vr_out_b = (fmi3ValueReference * 3)(*VR_OUTPUTS_BOOL)
    in_f, in_b = (fmi3Float64 * 6)(), (fmi3Boolean * 3)(True, False, True)
    out_f, out_b = (fmi3Float64 * 15)(), (fmi3Boolean * 3)()
    flags = [ctypes.byref(fmi3Boolean()) for _ in range(3)]
    last = ctypes.byref(fmi3Float64())
    set_f, set_b, do_step = fmu.fmi3SetFloat64, fmu.fmi3SetBoolean, fmu.fmi3DoStep
    get_f, get_b = fmu.fmi3GetFloat64, fmu.fmi3GetBoolean

    def step(k: int) -> object:
        in_f[:] = _INPUTS[k % len(_INPUTS)]
        set_f(inst, vr_in_f, 6, in_f, 6)
        set_b(inst, vr_in_b, 3, in_b, 3)
        do_step(inst, s.t, DT, True, *flags, last)
        get_f(inst, vr_out_f, 15, out_f, 15)
        get_b(inst, vr_out_b, 3, out_b, 3)
        s.t = out_f[0]
        return out_f

    return step


def _bare_ctypes(s: _Slave) -> Callable[[int], object]:
    dll = s.fmu.dll
    fns = [dll[n] for n in ("fmi3SetFloat64", "fmi3SetBoolean", "fmi3DoStep", "fmi3GetFloat64", "fmi3GetBoolean")]
    for f in fns:
        f.restype = ctypes.c_int
    set_f, set_b, do_step, get_f, get_b = fns
    inst = ctypes.c_void_p(s.fmu.component)
    u32, f64, b8, size = ctypes.c_uint32, ctypes.c_double, ctypes.c_bool, ctypes.c_size_t
    vr_in_f, vr_in_b = (u32 * 6)(*VR_INPUTS_F64), (u32 * 3)(*VR_INPUTS_BOOL)
    vr_out_f, vr_out_b = (u32 * 15)(*VR_OUTPUTS_F64), (u32 * 3)(*VR_OUTPUTS_BOOL)
    in_f, in_b, out_f, out_b = (f64 * 6)(), (b8 * 3)(True, False, True), (f64 * 15)(), (b8 * 3)()
    n3, n6, n15 = size(3), size(6), size(15)
    t_arg, dt_arg, true = f64(), f64(DT), b8(True)
    flags = [ctypes.pointer(b8()) for _ in range(3)]
    last = ctypes.pointer(f64())

    def step(k: int) -> object:
        in_f[:] = _INPUTS[k % len(_INPUTS)]
        set_f(inst, vr_in_f, n6, in_f, n6)
        set_b(inst, vr_in_b, n3, in_b, n3)
        t_arg.value = s.t
        do_step(inst, t_arg, dt_arg, true, *flags, last)
        get_f(inst, vr_out_f, n15, out_f, n15)
        get_b(inst, vr_out_b, n3, out_b, n3)
        s.t = out_f[0]
        return out_f

    return step


def _fmpy_high_level(s: _Slave) -> Callable[[int], object]:
    fmu = s.fmu
    vr_in_f, vr_in_b = list(VR_INPUTS_F64), list(VR_INPUTS_BOOL)
    vr_out_f, vr_out_b = list(VR_OUTPUTS_F64), list(VR_OUTPUTS_BOOL)
    flags = [True, False, True]

    def step(k: int) -> object:
        fmu.setFloat64(vr_in_f, _INPUTS[k % len(_INPUTS)])
        fmu.setBoolean(vr_in_b, flags)
        fmu.doStep(s.t, DT)
        out = fmu.getFloat64(vr_out_f)
        fmu.getBoolean(vr_out_b)
        s.t = out[0]
        return out

    return step


_INPUTS: list[list[Any]] = [list(_inputs(k)) for k in range(1000)]  # ctypes slice assignment wants lists


def _wrapper(p: ScaraFMU) -> Callable[[int], object]:
    inputs = [
        PlantInputs(
            torque=(u[0], u[1]), enable=True, hand_anchor=(u[2], u[3]), hand_velocity=(u[4], u[5]), hand_engaged=True
        )
        for u in _INPUTS
    ]
    step = p.step

    def call(k: int) -> object:
        return step(DT, inputs[k % len(inputs)])

    return call


def _c_model_us(p: ScaraFMU, repeats: int = 15) -> float:
    """Median cost [us] of the C model per 1 ms of plant time (one doStep(1 s) / 1000)."""
    inp = PlantInputs(torque=(0.5, -0.2), enable=True, hand_anchor=ANCHOR, hand_engaged=True)
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        p.step(1.0, inp)
        samples.append((time.perf_counter() - t0) / 1000.0)
    return percentiles_us(samples)[0]


def _ctypes_call_us(n: int = 100_000) -> float:
    """Median cost [us] of one argument-less ctypes call (libc getpid): the floor per FMI call."""
    getpid = ctypes.CDLL(None).getpid
    samples = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            getpid()
        samples.append((time.perf_counter() - t0) / n)
    return percentiles_us(samples)[0]


def main() -> None:
    """Measure and report."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("-n", type=int, default=50_000, help="steps per path")
    ap.add_argument("--rounds", type=int, default=10, help="interleaved rounds")
    ap.add_argument("--no-readme", action="store_true", help="print only")
    args = ap.parse_args()
    fmu_path = build_fmu()
    robot = load_robot()
    slaves = [_Slave(fmu_path, robot) for _ in range(3)]
    plant = ScaraFMU(robot, q0=Q0, fmu_path=fmu_path)
    try:
        paths: dict[str, Callable[[int], object]] = {
            "ScaraFMU.step": _wrapper(plant),
            "fmpy raw (fmi3* + ctypes arrays)": _fmpy_raw(slaves[0]),
            "bare ctypes (same 5 calls)": _bare_ctypes(slaves[1]),
            "fmpy high level (FMU3Slave lists)": _fmpy_high_level(slaves[2]),
        }
        samples: dict[str, list[float]] = {name: [] for name in paths}
        per_round = max(1, args.n // args.rounds)
        clock = time.perf_counter
        for r in range(args.rounds):
            for name, fn in paths.items():
                out = samples[name]
                for k in range(r * per_round, (r + 1) * per_round):
                    t0 = clock()
                    fn(k)
                    out.append(clock() - t0)
        with ScaraFMU(robot, q0=Q0, fmu_path=fmu_path) as p:
            c_model = _c_model_us(p)
    finally:
        plant.close()
        for s in slaves:
            s.close()

    stats = {name: percentiles_us(v) for name, v in samples.items()}
    raw_med = stats["fmpy raw (fmi3* + ctypes arrays)"][0]
    bare_med = stats["bare ctypes (same 5 calls)"][0]
    lines = [
        "One step = set 6 Float64 + 3 Boolean inputs, doStep(1 ms) = 10 RK4 steps of 0.1 ms, get 15 Float64 "
        "+ 3 Boolean outputs; hand engaged. `ScaraFMU.step` sets the Boolean inputs only when they change "
        "(here: never after the first step) and returns a `PlantOutputs`.",
        "",
        "| path | median [µs] | p99 [µs] | median / fmpy raw | median / bare ctypes |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    for name, (med, p99) in stats.items():
        lines.append(f"| {name} | {med:.2f} | {p99:.2f} | {med / raw_med:.2f} | {med / bare_med:.2f} |")
    lines.append(f"| C model alone, per 1 ms of plant time | {c_model:.2f} | | | |")
    lines.append("")
    lines.append(
        f"{args.n} steps per path in {args.rounds} interleaved rounds; target: ScaraFMU.step ≤ 10 µs median "
        "and ≤ 1.5 × the raw call."
    )
    lines.append(
        f"One argument-less ctypes call costs {_ctypes_call_us():.2f} µs on this machine, so five FMI calls plus the "
        "C model set the floor (bare ctypes row)."
    )
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    lines.append(f"Load average during the run: {load:.1f} (other work on the machine inflates p99).")
    body = "\n".join(lines)
    print(body)
    if not args.no_readme:
        update_readme("fmu_step", body)


if __name__ == "__main__":
    main()
