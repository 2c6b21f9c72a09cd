"""Pydantic v2 models of every message on the bus (JSON on the wire).

All floats are finite (NaN and inf are rejected with "Input should be a finite number") and
physically bounded (times in [0, TIME_MAX], |q| <= ANGLE_MAX, forces within FORCE_MAX, damping
in [0, DAMPING_MAX], ...: :mod:`contracts.fields`), so a valid message cannot overflow a core.
Joint vectors share one length; validated with ``context={"dof": n}`` they must have
exactly ``n`` entries. Cartesian vectors are planar (x, y). Every message carries
``schema_version``, the run's ``epoch`` (a new one each time the plant starts), a cycle
sequence number ``seq`` and a time ``time`` [s] (plant time unless the field says otherwise);
consumers trust ``epoch``, ``seq`` and ``time`` only as far as they are plausible
(:mod:`services.runtime.plausible`). Units are SI: rad, rad/s, m, m/s, N, N*m, N*s/m.
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, model_validator
from pydantic_core import InitErrorDetails, PydanticCustomError

from contracts.fields import (
    Angle,
    Count,
    Damping,
    Force,
    JointSpeed,
    Position,
    Speed,
    TaredForce,
    Time,
    Torque,
    Value,
)

SCHEMA_VERSION: Literal[1] = 1

AngleVec = Annotated[list[Angle], Field(min_length=1, max_length=16)]
JointSpeedVec = Annotated[list[JointSpeed], Field(min_length=1, max_length=16)]
TorqueVec = Annotated[list[Torque], Field(min_length=1, max_length=16)]
DampingVec = Annotated[list[Damping], Field(min_length=1, max_length=16)]
ForceVec2 = Annotated[tuple[Force, Force], Field(description="planar (x, y) [N]")]
TaredForceVec2 = Annotated[tuple[TaredForce, TaredForce], Field(description="planar (x, y) [N]")]
PositionVec2 = Annotated[tuple[Position, Position], Field(description="planar (x, y) [m]")]
SpeedVec2 = Annotated[tuple[Speed, Speed], Field(description="planar (x, y) [m/s]")]

T = TypeVar("T", bound="Message")


class Message(BaseModel):
    """Common header: schema version, cycle sequence number, time [s]."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    joint_fields: ClassVar[tuple[str, ...]] = ()
    #: ``time`` says when the message is *for*, up to two chain periods after the measurement
    #: it came from (setpoints, hand commands), not when it was measured.
    leads: ClassVar[bool] = False
    #: ``seq`` counts the sender's own messages (Events, LoopStats), not plant cycles.
    own_seq: ClassVar[bool] = False

    schema_version: Literal[1] = SCHEMA_VERSION
    epoch: Annotated[
        Count,
        Field(description="the run this message belongs to: drawn by the plant when it starts (0: none yet)"),
    ] = 0
    seq: Count
    time: Time

    @model_validator(mode="after")
    def _joint_lengths(self, info: ValidationInfo) -> Message:
        lengths = {name: len(getattr(self, name)) for name in self.joint_fields}
        if len(set(lengths.values())) > 1:
            raise ValueError(f"joint vectors differ in length: {lengths}")
        ctx = info.context if isinstance(info.context, dict) else {}
        dof = ctx.get("dof")
        if dof is not None:
            for name, n in lengths.items():
                if n != dof:
                    raise ValueError(f"{name} has {n} entries, the robot has {dof} joints")
        return self


class PlantStatus(BaseModel):
    """Plant status bits."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    enabled: bool = False
    brake: bool = True
    estop: bool = False
    watchdog: bool = False
    fault: bool = False
    end_stop: bool = False
    enabling: bool = False  # the handle's enabling switch is held (FMU: the hand is engaged)
    safety_stop: bool = False  # the safety monitor holds the arm until the enabling switch is pressed anew
    deadline_misses: Count = 0
    command_timeouts: Count = 0


class PlantTruth(BaseModel):
    """Simulation ground truth (FMU plant only), for logging and tests."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    ee: PositionVec2  # tool-point position [m]
    contact_force: TaredForceVec2  # hand force on the tool, base frame [N]
    qd: Annotated[list[JointSpeed], Field(max_length=16)]  # exact joint velocities [rad/s]


class Applied(BaseModel):
    """What the plant applied over the cycle that ended in this state: the command's ``seq``
    (-1: none), torque [N*m], enable, brake, and what the position controller said of its
    reference: the age [s] of the measurement behind it (None: no setpoint) and whether it held."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    seq: Annotated[int, Field(ge=-1, le=2**53)] = -1
    torque: TorqueVec = [0.0, 0.0]
    enable: bool = False
    brake: bool = True
    setpoint_age: Time | None = None
    holding: bool = False


class PlantState(Message):
    """State k of the plant, published each cycle: the clock of the whole loop.

    q [rad] from the encoders, qd [rad/s] estimated by the plant side, force_raw [N] in the
    force-sensor (tool) frame, before taring; ``applied``: the command it applied to get here.
    """

    joint_fields: ClassVar[tuple[str, ...]] = ("q", "qd")
    q: AngleVec
    qd: JointSpeedVec
    force_raw: ForceVec2
    status: PlantStatus = PlantStatus()
    source: Literal["fmu", "board"]
    applied: Applied = Applied()
    truth: PlantTruth | None = None


class PlantTrace(Message):
    """The states of the last chain period (``seq``/``time``: the newest), for the recorder."""

    states: Annotated[list[PlantState], Field(min_length=1, max_length=100)]


class ForceSample(Message):
    """Operator force [N] in the base frame, tared and filtered; invalid samples carry zero force.

    It carries what its consumers need of the state it was computed from (``seq``, ``time``):
    the joint angles q [rad], the enabling switch, and ``engaged`` (motors on, brake off, and
    the position controller following its setpoints rather than holding the arm).
    ``taring``: the bias is still being collected (the enabling switch is not honoured yet).
    """

    joint_fields: ClassVar[tuple[str, ...]] = ("q",)
    force: TaredForceVec2
    valid: bool
    taring: bool = False
    q: AngleVec
    enabling: bool = False
    engaged: bool = False


class DampingCommand(Message):
    """Supervisor output: dexterity kappa [-], Cartesian damping b_c [N*s/m], joint damping b_j [N*m*s/rad]."""

    joint_fields: ClassVar[tuple[str, ...]] = ("b_j", "joint_zones")
    kappa: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]
    b_c: Damping
    b_j: DampingVec
    singular_zone: bool
    joint_zones: Annotated[list[bool], Field(min_length=1, max_length=16)]


class JointSetpoint(Message):
    """Desired joint motion q_des [rad], qd_des [rad/s]; ``mode`` says who drives it.

    ``guiding``: the impedance loop (the operator's hand); ``replay`` / ``hold``: a replayed or
    offline trajectory, moving or holding its end points, which wins over guiding while it
    comes; ``idle``: the impedance loop has nothing to drive (enabling switch released, arm at
    rest), so the position controller holds the arm where it is.

    ``time`` is the plant time [s] the arm should be at ``q_des``; ``source_time`` [s] the time of
    the state it was computed from. Between setpoints the position controller extrapolates
    with ``qd_des`` (:class:`services.position.core.Reference`).
    """

    joint_fields: ClassVar[tuple[str, ...]] = ("q_des", "qd_des")
    leads: ClassVar[bool] = True
    q_des: AngleVec
    qd_des: JointSpeedVec
    mode: Literal["guiding", "replay", "hold", "idle"] = "guiding"
    source_time: Time


class MotorCommand(Message):
    """Joint torques [N*m] answering PlantState ``seq``; ``enable`` False means torque off.

    ``setpoint_age`` [s]: how old the measurement behind the reference is (None: no setpoint);
    ``holding``: the controller holds the arm (no fresh setpoint). The plant echoes both.
    """

    joint_fields: ClassVar[tuple[str, ...]] = ("torque",)
    torque: TorqueVec
    enable: bool
    brake: bool = False
    setpoint_age: Time | None = None
    holding: bool = False


class HandCommand(Message):
    """Simulated operator's hand anchor: position [m], velocity [m/s], engaged (gripping);
    ``time``: when the hand is there (one chain period after the state it answers)."""

    leads: ClassVar[bool] = True

    anchor: PositionVec2
    anchor_velocity: SpeedVec2
    engaged: bool


class Event(Message):
    """Something worth a line in the log: zone entry/exit, watchdog, fault, invalid input."""

    own_seq: ClassVar[bool] = True

    kind: Literal[
        "zone_entered",
        "zone_left",
        "watchdog",
        "safety",
        "fault",
        "invalid_input",
        "access_refused",
        "deadline_miss",
        "started",
        "stopped",
    ]
    service: Annotated[str, Field(min_length=1, max_length=64)]
    zone: Annotated[str, Field(max_length=64)] | None = None
    value: Value | None = None
    detail: Annotated[str, Field(max_length=1000)] = ""


class InputStats(BaseModel):
    """One input of a service over the last stats window: messages received, age on arrival
    [ms] (the consumer's plant time minus the message's time: p50, p99, max), stale ones (by
    the service's own rule), and ones passed over for a newer one (realtime catching up)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    received: Count = 0
    age_ms: tuple[Value, Value, Value] = (0.0, 0.0, 0.0)
    stale: Count = 0
    skipped: Count = 0


class LoopStats(Message):
    """A service's loop statistics over the last window (about 1 s of wall time).

    rate_hz: cycles per second of wall time; cycles: in the window; inputs: per topic key;
    published: messages per topic key; inbox_depth: messages waiting at the end; cpu_percent:
    of one core, user + system; extra: service-specific figures (e.g. ``chain_lag_ms_p99``).
    """

    own_seq: ClassVar[bool] = True
    service: Annotated[str, Field(min_length=1, max_length=64)]
    window_s: Time
    rate_hz: Annotated[float, Field(ge=0, le=1e6, allow_inf_nan=False)]
    cycles: Count
    inputs: Annotated[dict[str, InputStats], Field(max_length=32)] = {}
    published: Annotated[dict[str, Count], Field(max_length=32)] = {}
    inbox_depth: Count = 0
    dropped: Count = 0
    cpu_percent: Annotated[float, Field(ge=0, le=1e4, allow_inf_nan=False)] = 0.0
    extra: Annotated[dict[str, Value], Field(max_length=32)] = {}


MESSAGES: dict[str, type[Message]] = {
    m.__name__: m
    for m in (
        PlantState,
        PlantTrace,
        ForceSample,
        DampingCommand,
        JointSetpoint,
        MotorCommand,
        HandCommand,
        Event,
        LoopStats,
    )
}


#: Largest payload [bytes] a message may have (a PlantState is ~350 bytes, an Event ~1.2 kB at most).
MAX_PAYLOAD_BYTES = 16 * 1024


def decode(model: type[T], payload: bytes | bytearray | memoryview | str, dof: int | None = None) -> T:
    """Validate a JSON payload as ``model``; raises pydantic.ValidationError on any problem,
    including a payload longer than :data:`MAX_PAYLOAD_BYTES` (rejected before parsing)."""
    context: dict[str, Any] | None = {"dof": dof} if dof is not None else None
    data = payload if isinstance(payload, str | bytes | bytearray) else bytes(payload)
    if len(data) > MAX_PAYLOAD_BYTES:
        raise ValidationError.from_exception_data(
            model.__name__,
            [
                InitErrorDetails(
                    type=PydanticCustomError(
                        "payload_too_large",
                        "payload longer than the {limit} bytes a message may have",
                        {"limit": MAX_PAYLOAD_BYTES},
                    ),
                    loc=(),
                    input=None,
                )
            ],
        )
    return model.model_validate_json(data, context=context)


B = TypeVar("B", bound=BaseModel)

#: Per model: every field in declaration order with its default (required ones: a placeholder),
#: and the names of the required fields (:func:`built`).
_TEMPLATES: dict[type[BaseModel], tuple[dict[str, Any], frozenset[str]]] = {}


def built(model: type[B], /, **fields: Any) -> B:
    """``model`` from a node's own, trusted ``fields`` without validation: what a loop builds
    every cycle (the plant's state, the servo's command), which every receiver validates on
    decode. Like ``model_construct`` (same fields, same order, the same JSON) at half its
    cost (the plant calls it five times per 1 kHz cycle; pydantic's walks every field and
    copies every default each time). Defaults are shared, not copied: a built message
    is never changed in place. Raises TypeError on a missing required field or an unknown one.
    """
    shape = _TEMPLATES.get(model)
    if shape is None:
        template = {
            name: (None if f.is_required() else f.get_default(call_default_factory=True))
            for name, f in model.model_fields.items()
        }
        required = frozenset(name for name, f in model.model_fields.items() if f.is_required())
        shape = _TEMPLATES[model] = (template, required)
    template, required = shape
    d = template.copy()
    d.update(fields)  # known keys keep their place: the field order, as in the model's own JSON
    if len(d) != len(template) or not required <= fields.keys():
        unknown = sorted(set(fields) - set(template))
        missing = sorted(required - fields.keys())
        raise TypeError(f"{model.__name__}: unknown fields {unknown}, missing {missing}")
    m = model.__new__(model)
    object.__setattr__(m, "__dict__", d)
    object.__setattr__(m, "__pydantic_fields_set__", set(fields))
    object.__setattr__(m, "__pydantic_extra__", None)
    object.__setattr__(m, "__pydantic_private__", None)
    return m


# ---------------------------------------------------------------- the teach pendant
#: A taught path's name: what the pendant may ask the recorder to call a file (no path, no dots).
PathName = Annotated[str, Field(pattern=r"^[A-Za-z0-9_\-]{1,64}$")]


class StopRequest(Message):
    """The pendant's stop button: torque off and brake on at once, latched until the plant
    restarts (``time``: the plant time of the press [s], the newest state's time plus the wall time
    from its arrival to the press). It can only make the
    robot safer, so it needs no enabling switch."""

    own_seq: ClassVar[bool] = True  # the pendant counts its requests

    reason: Annotated[str, Field(max_length=200)] = ""


class HandTarget(Message):
    """A person's hand on the pendant (simulation only): where the hand wants the tool [m] in
    the base frame, and ``engaged``: the mouse button is held (the enabling switch). The
    simulated operator's hand grips at the tool point and follows the target at a bounded speed
    and force (:class:`services.operator.core.PendantHand`)."""

    own_seq: ClassVar[bool] = True  # the pendant counts its requests

    target: PositionVec2
    engaged: bool


class TeachCommand(Message):
    """Start or stop recording a taught path ``name`` (the recorder writes ``taught/<name>.mcap``
    beside its run recording; the name is checked, never a path)."""

    own_seq: ClassVar[bool] = True  # the pendant counts its requests

    action: Literal["start", "stop"]
    name: PathName


class SupervisorMode(Message):
    """Fuzzy supervision on (``supervised``) or the conventional baseline (off), for the
    impedance service: simulation plants only, switched only while nobody guides."""

    own_seq: ClassVar[bool] = True  # the pendant counts its requests

    supervised: bool


MESSAGES.update({m.__name__: m for m in (StopRequest, HandTarget, TeachCommand, SupervisorMode)})
