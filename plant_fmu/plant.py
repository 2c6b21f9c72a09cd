"""Python wrapper of the ScaraPlant FMU: instantiate, set every parameter from the robot model, step.

The robot model is any object shaped like :class:`RobotModel` (the robot YAML's model is one):
this package imports nothing from the services that use it.

``ScaraFMU.step`` is the 1 kHz path: the value-reference and value arrays are ctypes arrays
allocated once, and the FMI functions are called through their own ctypes function pointers
(five calls: set Float64 and Boolean inputs, doStep, get Float64 and Boolean outputs).
Everything else goes through fmpy's ``FMU3Slave``.
"""

from __future__ import annotations

import ctypes
import math
import shutil
import tempfile
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, Protocol

FMI_OK_OR_WARNING: Final = 1

# Value references, as in plant_fmu/ScaraPlant/modelDescription.xml (checked by the tests).
VR_TIME: Final = 0
VR_INPUTS_F64: Final = (41, 42, 43, 44, 45, 46)  # torque_1/2, hand_anchor_x/y, hand_velocity_x/y
VR_OUTPUTS_F64: Final = (VR_TIME, *range(47, 61))  # time, q1 ... torque_applied_2
VR_INPUTS_BOOL: Final = (100, 101, 102)  # enable, brake, hand_engaged
VR_OUTPUTS_BOOL: Final = (103, 104, 105)  # end_stop_1, end_stop_2, brake_engaged

# FMU3Slave construction changes the working directory for a moment: serialise it.
_LOAD_LOCK = threading.Lock()


# ------------------------------------------------------------------ the robot model the FMU needs
class LinkModel(Protocol):
    """A rigid link: length [m], mass [kg], COM distance from its joint [m], inertia about the COM [kg*m^2]."""

    @property
    def length(self) -> float: ...
    @property
    def mass(self) -> float: ...
    @property
    def com(self) -> float: ...
    @property
    def inertia(self) -> float: ...


class MotorModel(Protocol):
    """Motor and gear: rotor inertia [kg*m^2, motor side], gear ratio, torque limit [N*m, joint
    side], encoder counts per motor revolution, brake slip torque [N*m, joint side]; ``gear``: a
    gear compliance (None: a rigid joint, the only kind the FMU simulates)."""

    @property
    def rotor_inertia(self) -> float: ...
    @property
    def gear_ratio(self) -> float: ...
    @property
    def torque_max(self) -> float: ...
    @property
    def encoder_counts_per_rev(self) -> int: ...
    @property
    def brake_torque(self) -> float: ...
    @property
    def gear(self) -> object | None: ...


class FrictionModel(Protocol):
    """Joint-side friction: viscous [N*m*s/rad] and Coulomb [N*m]."""

    @property
    def viscous(self) -> float: ...
    @property
    def coulomb(self) -> float: ...


class JointModel(Protocol):
    """A revolute joint: range [deg], end stop offset past the range [deg], motor, friction."""

    @property
    def range_deg(self) -> tuple[float, float]: ...
    @property
    def end_stop_offset_deg(self) -> float: ...
    @property
    def motor(self) -> MotorModel: ...
    @property
    def friction(self) -> FrictionModel: ...


class SpringDamperModel(Protocol):
    """A spring and a damper: [N*m/rad] and [N*m*s/rad] at a joint, [N/m] and [N*s/m] at the hand."""

    @property
    def stiffness(self) -> float: ...
    @property
    def damping(self) -> float: ...


class ForceSensorModel(Protocol):
    """The 2-axis force sensor in the tool frame: range [N], noise std [N], bias (x, y) [N]."""

    @property
    def range(self) -> float: ...
    @property
    def noise_std(self) -> float: ...
    @property
    def bias(self) -> tuple[float, float]: ...


class RobotModel(Protocol):
    """What the FMU takes from a robot model: links and joints (``dof`` of each), end stops,
    brakes, the friction model's smoothing velocity [rad/s], the force sensor and the hand."""

    @property
    def name(self) -> str: ...
    @property
    def dof(self) -> int: ...
    @property
    def links(self) -> Sequence[LinkModel]: ...
    @property
    def joints(self) -> Sequence[JointModel]: ...
    @property
    def end_stop(self) -> SpringDamperModel: ...
    @property
    def brake(self) -> SpringDamperModel: ...
    @property
    def friction_smoothing_velocity(self) -> float: ...
    @property
    def force_sensor(self) -> ForceSensorModel: ...
    @property
    def hand(self) -> SpringDamperModel: ...


@dataclass(frozen=True, slots=True, init=False)
class PlantInputs:
    """Inputs held over one step.

    torque: motor torque commands, joint side [N*m] (saturated at torque_max in the plant);
    enable: motor power (False gives zero motor torque); brake: holding brakes on both joints;
    hand_anchor: the operator's hand position at the step start, base frame [m];
    hand_velocity: its velocity [m/s] (the anchor moves with it during the step);
    hand_engaged: the hand spring-damper acts on the tool point.
    """

    torque: tuple[float, float] = (0.0, 0.0)
    enable: bool = False
    brake: bool = False
    hand_anchor: tuple[float, float] = (0.0, 0.0)
    hand_velocity: tuple[float, float] = (0.0, 0.0)
    hand_engaged: bool = False

    def __init__(
        self,
        torque: tuple[float, float] = (0.0, 0.0),
        enable: bool = False,
        brake: bool = False,
        hand_anchor: tuple[float, float] = (0.0, 0.0),
        hand_velocity: tuple[float, float] = (0.0, 0.0),
        hand_engaged: bool = False,
    ) -> None:
        # the dataclass __init__ of these fields, through the slots' descriptors (a simulated
        # operator's hand builds one per 1 kHz step; see _make_outputs)
        s = _SET_INPUTS
        s[0](self, torque)
        s[1](self, enable)
        s[2](self, brake)
        s[3](self, hand_anchor)
        s[4](self, hand_velocity)
        s[5](self, hand_engaged)


_SET_INPUTS = [PlantInputs.__dict__[name].__set__ for name in PlantInputs.__slots__]


@dataclass(frozen=True, slots=True)
class PlantOutputs:
    """Plant outputs at the end of a step.

    t [s]; q: encoder angles (quantised) [rad]; q_true [rad] and qd [rad/s]: truth;
    force_sensor: hand force in the tool frame (x along link 2) with bias and noise [N];
    ee: tool point, base frame [m]; contact_force: hand force on the tool point, base frame [N];
    end_stop: joint was past an end stop during the step; brake_engaged: the brakes act;
    torque_applied: motor torque after enable and saturation, joint side [N*m].
    """

    t: float
    q: tuple[float, float]
    q_true: tuple[float, float]
    qd: tuple[float, float]
    force_sensor: tuple[float, float]
    ee: tuple[float, float]
    contact_force: tuple[float, float]
    end_stop: tuple[bool, bool]
    brake_engaged: bool
    torque_applied: tuple[float, float]


@dataclass(frozen=True, slots=True, eq=False)
class PlantState:
    """An opaque saved FMU state, valid only for the :class:`ScaraFMU` that made it."""

    handle: Any
    owner: int


# A frozen dataclass's __init__ sets each field through object.__setattr__; writing the slots
# through their descriptors takes about half as long (the 1 kHz path builds one per step).
_S = [PlantOutputs.__dict__[name].__set__ for name in PlantOutputs.__slots__]
_new_object = object.__new__


def _make_outputs(r: list[float], b: list[bool]) -> PlantOutputs:
    """PlantOutputs from the Float64 outputs ``r`` (time first) and Boolean outputs ``b``."""
    o: PlantOutputs = _new_object(PlantOutputs)
    s = _S
    s[0](o, r[0])
    s[1](o, (r[1], r[2]))
    s[2](o, (r[3], r[4]))
    s[3](o, (r[5], r[6]))
    s[4](o, (r[7], r[8]))
    s[5](o, (r[9], r[10]))
    s[6](o, (r[11], r[12]))
    s[7](o, (b[0], b[1]))
    s[8](o, b[2])
    s[9](o, (r[13], r[14]))
    return o


def robot_parameters(robot: RobotModel) -> dict[str, float | int]:
    """Every FMU parameter that ``robot`` defines, by FMU variable name, in SI units (rad)."""
    if robot.dof != 2:
        raise ValueError(f"ScaraPlant is a 2-joint arm, robot {robot.name!r} has {robot.dof} joints")
    if any(j.motor.gear is not None for j in robot.joints):
        raise ValueError(
            f"robot {robot.name!r}: ScaraPlant has rigid joints; a gear compliance (joints[i].motor.gear) "
            "is modelled by check-stability only"
        )
    p: dict[str, float | int] = {}
    for i, link in enumerate(robot.links, 1):
        p[f"link{i}_length"] = link.length
        p[f"link{i}_mass"] = link.mass
        p[f"link{i}_com"] = link.com
        p[f"link{i}_inertia"] = link.inertia
    for i, joint in enumerate(robot.joints, 1):
        p[f"joint{i}_q_min"] = math.radians(joint.range_deg[0])
        p[f"joint{i}_q_max"] = math.radians(joint.range_deg[1])
        p[f"joint{i}_end_stop_offset"] = math.radians(joint.end_stop_offset_deg)
        p[f"joint{i}_rotor_inertia"] = joint.motor.rotor_inertia
        p[f"joint{i}_gear_ratio"] = joint.motor.gear_ratio
        p[f"joint{i}_torque_max"] = joint.motor.torque_max
        p[f"joint{i}_encoder_counts"] = joint.motor.encoder_counts_per_rev
        p[f"joint{i}_viscous"] = joint.friction.viscous
        p[f"joint{i}_coulomb"] = joint.friction.coulomb
        p[f"joint{i}_brake_torque"] = joint.motor.brake_torque
    p["end_stop_stiffness"] = robot.end_stop.stiffness
    p["end_stop_damping"] = robot.end_stop.damping
    p["brake_stiffness"] = robot.brake.stiffness
    p["brake_damping"] = robot.brake.damping
    p["friction_smoothing_velocity"] = robot.friction_smoothing_velocity
    p["force_sensor_range"] = robot.force_sensor.range
    p["force_sensor_noise_std"] = robot.force_sensor.noise_std
    p["force_sensor_bias_x"] = robot.force_sensor.bias[0]
    p["force_sensor_bias_y"] = robot.force_sensor.bias[1]
    p["hand_stiffness"] = robot.hand.stiffness
    p["hand_damping"] = robot.hand.damping
    return p


class FmuLibrary:
    """One extracted ScaraPlant FMU (its model description and a folder with its binary) and the
    fmpy slaves loaded from it, which the :class:`ScaraFMU` instances made from it take and give
    back.

    A Monte Carlo over thousands of short runs makes thousands of instances: extracting the
    archive, reading its model description and loading the library through fmpy's wrappers
    cost ~15 ms each time, a quarter of a study run, so a process keeps one library per FMU
    (:func:`shared_library`) and frees only the instance after each run. Instances are
    independent: the model keeps all its state in the instance (the C sources have no mutable
    globals) and each gets its parameters and initialisation anew.
    """

    def __init__(self, fmu_path: Path) -> None:
        from fmpy import extract, read_model_description

        self.path = fmu_path
        self.dir = Path(tempfile.mkdtemp(prefix="scaraplant-"))
        try:
            self.md = read_model_description(str(fmu_path))
            extract(str(fmu_path), unzipdir=self.dir)
        except BaseException:
            shutil.rmtree(self.dir, ignore_errors=True)
            raise
        self.vars = {v.name: v for v in self.md.modelVariables}
        self._free: list[Any] = []  # slaves whose library is loaded and whose instance was freed
        self._lock = threading.Lock()
        self.closed = False

    def take(self) -> Any:
        """A loaded fmpy ``FMU3Slave`` without an instance (one given back, or a new one)."""
        from fmpy.fmi3 import FMU3Slave

        with self._lock:
            if self.closed:
                raise RuntimeError(f"the FMU library of {self.path} is closed")
            if self._free:
                return self._free.pop()
        with _LOAD_LOCK:
            return FMU3Slave(
                guid=self.md.guid,
                unzipDirectory=str(self.dir),
                modelIdentifier=self.md.coSimulation.modelIdentifier,
                instanceName="ScaraPlant",
            )

    def give_back(self, slave: Any) -> None:
        """Free ``slave``'s instance (if any) and keep its loaded library for the next :meth:`take`."""
        if slave.component:
            slave.fmi3FreeInstance(slave.component)
            slave.component = None
        with self._lock:
            if not self.closed:
                self._free.append(slave)
                return
        slave.freeLibrary()

    def close(self) -> None:
        """Unload every library given back and delete the extracted files (idempotent)."""
        with self._lock:
            self.closed, free, self._free = True, self._free, []
        for slave in free:
            slave.freeLibrary()
        shutil.rmtree(self.dir, ignore_errors=True)


_SHARED: dict[tuple[str, int, int], FmuLibrary] = {}
_SHARED_LOCK = threading.Lock()


def shared_library(fmu_path: Path | None = None) -> FmuLibrary:
    """This process's :class:`FmuLibrary` of ``fmu_path`` (default: the built FMU), made on first
    use (again if the file changed) and closed when the process exits, a pool worker included."""
    import multiprocessing.util

    if fmu_path is None:
        from plant_fmu.build import build_fmu

        fmu_path = build_fmu()
    st = fmu_path.stat()
    key = (str(fmu_path.resolve()), st.st_mtime_ns, st.st_size)
    with _SHARED_LOCK:
        lib = _SHARED.get(key)
        if lib is None or lib.closed:
            lib = _SHARED[key] = FmuLibrary(fmu_path)
            # multiprocessing's exit hook runs in the main process and in pool workers alike
            # (workers leave through os._exit, which skips atexit)
            multiprocessing.util.Finalize(lib, lib.close, exitpriority=10)
        return lib


class ScaraFMU:
    """The ScaraPlant FMU, instantiated and initialised from a :class:`RobotModel`.

    Parameters come from ``robot`` (the robot YAML is the single source of truth); ``seed`` seeds
    the force-sensor noise, ``q0`` [rad] is the start pose, ``solver_step`` [s] the internal
    RK4 step. ``overrides`` sets further FMU parameters by name (e.g. ``brake_stiffness``),
    applied after those from the robot. Bad values raise :class:`ValueError` naming the
    parameter. ``library``: a :class:`FmuLibrary` to take the loaded FMU from and give it back
    to on :meth:`close` (default: one of its own, extracted here and deleted on close). Use as a
    context manager or call :meth:`close`.
    """

    def __init__(
        self,
        robot: RobotModel,
        *,
        seed: int = 0,
        q0: tuple[float, float] = (0.0, 0.0),
        solver_step: float = 1e-4,
        fmu_path: Path | None = None,
        overrides: Mapping[str, float | int] | None = None,
        library: FmuLibrary | None = None,
    ) -> None:
        self._own_library = library is None
        if library is None:
            if fmu_path is None:
                from plant_fmu.build import build_fmu

                fmu_path = build_fmu()
            library = FmuLibrary(fmu_path)
        self._closed = False
        self._fmu: Any = None
        self._states: dict[int, PlantState] = {}
        self._messages: list[str] = []
        self._library = library
        self._tmp = self._library.dir
        self._vars = self._library.vars
        try:
            fmu = self._fmu = self._library.take()
            self._log_cb = self._on_log  # keep a reference for the C side
            fmu.instantiate(logMessage=self._log_cb)
            params: dict[str, float | int] = {
                **robot_parameters(robot),
                "solver_step": solver_step,
                "q1_start": q0[0],
                "q2_start": q0[1],
                "seed": seed,
                **(overrides or {}),
            }
            for name, value in params.items():
                self._set_parameter(name, value)
            self._call_checked("initialization", lambda: fmu.enterInitializationMode(startTime=0.0))
            self._call_checked("initialization", fmu.exitInitializationMode)
            self._setup_fast_path()
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ setup helpers
    def _on_log(self, env: object, status: int, category: bytes, message: bytes) -> None:
        self._messages.append(message.decode("utf-8", "replace"))
        del self._messages[:-20]

    def _last_message(self) -> str:
        return self._messages[-1] if self._messages else "no message from the FMU"

    def _call_checked(self, what: str, fn: Callable[[], object]) -> None:
        from fmpy.fmi1 import FMICallException

        try:
            fn()
        except FMICallException as e:
            raise ValueError(f"ScaraPlant refused the {what}: {self._last_message()}") from e

    def _set_parameter(self, name: str, value: float | int) -> None:
        var = self._vars.get(name)
        if var is None or var.causality != "parameter":
            raise ValueError(f"ScaraPlant has no parameter {name!r}")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"parameter {name} must be a number, got {value!r}")
        fmu = self._fmu
        setters: dict[str, Callable[[list[int], list[Any]], object]] = {
            "Float64": fmu.setFloat64,
            "Int32": fmu.setInt32,
            "UInt64": fmu.setUInt64,
        }
        if var.type != "Float64" and (not float(value).is_integer() or (var.type == "UInt64" and value < 0)):
            raise ValueError(f"parameter {name} = {value!r} is refused: must be a {var.type} integer")
        v: float | int = float(value) if var.type == "Float64" else int(value)
        self._call_checked(f"parameter {name} = {value!r}", lambda: setters[var.type]([var.valueReference], [v]))

    def _setup_fast_path(self) -> None:
        dll = self._fmu.dll
        # Fresh function pointers without argtypes (fmpy's carry argtypes, whose per-call
        # conversions cost more than the C model): every argument is a ready ctypes object.
        self._set_f64 = dll["fmi3SetFloat64"]
        self._set_bool = dll["fmi3SetBoolean"]
        self._get_f64 = dll["fmi3GetFloat64"]
        self._get_bool = dll["fmi3GetBoolean"]
        self._do_step = dll["fmi3DoStep"]
        for f in (self._set_f64, self._set_bool, self._get_f64, self._get_bool, self._do_step):
            f.restype = ctypes.c_int
        u32, f64, b8 = ctypes.c_uint32, ctypes.c_double, ctypes.c_bool
        self._inst = ctypes.c_void_p(self._fmu.component)
        self._vr_in_f = (u32 * 6)(*VR_INPUTS_F64)
        self._vr_in_b = (u32 * 3)(*VR_INPUTS_BOOL)
        self._vr_out_f = (u32 * 15)(*VR_OUTPUTS_F64)
        self._vr_out_b = (u32 * 3)(*VR_OUTPUTS_BOOL)
        self._in_f = (f64 * 6)()
        self._in_b = (b8 * 3)()
        self._out_f = (f64 * 15)()
        self._out_b = (b8 * 3)()
        self._n6, self._n3, self._n15 = ctypes.c_size_t(6), ctypes.c_size_t(3), ctypes.c_size_t(15)
        self._t_arg, self._dt_arg, self._true = f64(), f64(), b8(True)
        self._flags = [ctypes.pointer(b8()) for _ in range(3)]
        self._last_t = ctypes.pointer(f64())
        self._bool_inputs: tuple[bool, bool, bool] | None = None  # last Boolean inputs set
        # argument tuples of the five calls (star-unpacking beats attribute look-ups)
        inst = self._inst
        self._a_set_f = (inst, self._vr_in_f, self._n6, self._in_f, self._n6)
        self._a_set_b = (inst, self._vr_in_b, self._n3, self._in_b, self._n3)
        self._a_step = (inst, self._t_arg, self._dt_arg, self._true, *self._flags, self._last_t)
        self._a_get_f = (inst, self._vr_out_f, self._n15, self._out_f, self._n15)
        self._a_get_b = (inst, self._vr_out_b, self._n3, self._out_b, self._n3)
        self._read_outputs()

    # ------------------------------------------------------------------ stepping
    def _read_outputs(self) -> PlantOutputs:
        if self._get_f64(*self._a_get_f) > FMI_OK_OR_WARNING:
            raise RuntimeError(f"fmi3GetFloat64 failed: {self._last_message()}")
        if self._get_bool(*self._a_get_b) > FMI_OK_OR_WARNING:
            raise RuntimeError(f"fmi3GetBoolean failed: {self._last_message()}")
        r = self._out_f[:]
        b = self._out_b[:]
        self._time = r[0]
        return _make_outputs(r, b)

    def step(self, dt: float, inp: PlantInputs) -> PlantOutputs:
        """Hold ``inp`` for ``dt`` [s], advance the plant and return its outputs at the new time."""
        return self.drive(dt, inp.torque, inp.enable, inp.brake, inp)

    def drive(self, dt: float, torque: Sequence[float], enable: bool, brake: bool, hand: PlantInputs) -> PlantOutputs:
        """:meth:`step` with the motor inputs given apart: ``torque`` [N*m], ``enable`` and
        ``brake`` from these, the hand (anchor, velocity, engaged) from ``hand`` (its own motor
        fields are not read). The 1 kHz path of a caller that keeps one hand input over many
        steps: no PlantInputs is built per step."""
        fin = self._in_f
        fin[0], fin[1] = torque
        fin[2], fin[3] = hand.hand_anchor
        fin[4], fin[5] = hand.hand_velocity
        if self._set_f64(*self._a_set_f) > FMI_OK_OR_WARNING:
            raise RuntimeError(f"fmi3SetFloat64 failed: {self._last_message()}")
        flags = (enable, brake, hand.hand_engaged)
        if flags != self._bool_inputs:  # the FMU keeps its inputs: set the switches only when they change
            fb = self._in_b
            fb[0], fb[1], fb[2] = flags
            if self._set_bool(*self._a_set_b) > FMI_OK_OR_WARNING:
                raise RuntimeError(f"fmi3SetBoolean failed: {self._last_message()}")
            self._bool_inputs = flags
        self._t_arg.value = self._time
        self._dt_arg.value = dt
        if self._do_step(*self._a_step) > FMI_OK_OR_WARNING:
            raise RuntimeError(f"fmi3DoStep failed: {self._last_message()}")
        return self._read_outputs()

    def outputs(self) -> PlantOutputs:
        """The outputs at the current time (without stepping)."""
        return self._read_outputs()

    @property
    def time(self) -> float:
        """Current FMU time [s]."""
        return self._time

    @property
    def solver_steps(self) -> int:
        """Internal RK4 steps taken since initialization."""
        return int(self._fmu.getInt64([self._vars["solver_steps"].valueReference])[0])

    def get_real(self, name: str) -> float:
        """Any Float64 variable by name (parameters in SI units)."""
        return float(self._fmu.getFloat64([self._vars[name].valueReference])[0])

    # ------------------------------------------------------------------ FMU state
    def get_state(self) -> PlantState:
        """Save the complete FMU state (restore with :meth:`set_state`, release with :meth:`free_state`)."""
        s = PlantState(self._fmu.getFMUState(), id(self))
        self._states[id(s)] = s
        return s

    def set_state(self, s: PlantState) -> None:
        """Restore a state saved by :meth:`get_state` of this instance (bit-identical)."""
        self._own(s)
        self._fmu.setFMUState(s.handle)
        self._bool_inputs = None  # the restored state has its own inputs
        self._read_outputs()

    def free_state(self, s: PlantState) -> None:
        """Release a saved state."""
        self._own(s)
        self._fmu.freeFMUState(s.handle)
        del self._states[id(s)]

    def _own(self, s: PlantState) -> None:
        if s.owner != id(self) or id(s) not in self._states:
            raise ValueError("this state was not saved by this ScaraFMU (or was freed)")

    # ------------------------------------------------------------------ clean-up
    def close(self) -> None:
        """Free the instance and give the loaded FMU back to its library; with a library of its
        own, unload it and delete the extracted files (idempotent)."""
        if self._closed:
            return
        self._closed = True
        fmu = self._fmu
        if fmu is not None:
            if fmu.component:
                for s in list(self._states.values()):
                    fmu.freeFMUState(s.handle)
            self._states.clear()
            self._library.give_back(fmu)
        if self._own_library:
            self._library.close()

    def __enter__(self) -> ScaraFMU:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        if not getattr(self, "_closed", True):
            self.close()
