"""The service registry: every service of a robot's bus, in launch order.

One list for the deploy files (which services a host may run), the process entry point, the
launcher (start order: the recorder first, so it sees cycle 0; the plant, the clock, last)
and the recorder (one event stream per service).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

from contracts.messages import (
    DampingCommand,
    Event,
    ForceSample,
    HandCommand,
    JointSetpoint,
    Message,
    MotorCommand,
    PlantState,
)

#: Every service, in launch order. ``replay`` is started per run by ``leadthrough replay`` and
#: the position-tracking experiment, never placed on a host by a deploy file.
ServiceName = Literal["recorder", "sensor", "supervisor", "impedance", "position", "operator", "replay", "plant"]
SERVICES: tuple[ServiceName, ...] = get_args(ServiceName)
#: Services a deploy file must place on some host.
REQUIRED: tuple[ServiceName, ...] = ("sensor", "supervisor", "impedance", "position", "plant")
#: Services a deploy file may place on a host.
PLACEABLE: tuple[ServiceName, ...] = tuple(s for s in SERVICES if s != "replay")


# ---------------------------------------------------------------------- the message graph
@dataclass(frozen=True)
class Topic:
    """One key of the bus: ``key`` below ``leadthrough/<robot>/`` (``{service}`` stands for each
    publisher), the message type, which services publish and subscribe it, its rate (``plant``,
    ``chain``, ``event``) and whether the recorder keeps it."""

    key: str
    message: type[Message]
    publishers: tuple[ServiceName, ...]
    subscribers: tuple[ServiceName, ...]
    rate: str
    doc: str
    recorded: bool = True


_ALL: tuple[ServiceName, ...] = SERVICES
_STATE_READERS: tuple[ServiceName, ...] = ("sensor", "supervisor", "impedance", "position", "operator", "replay")

#: Every key of a robot's bus. The services' subscriptions and the routers' access control
#: (services/common/security.py) are derived from it.
TOPICS: tuple[Topic, ...] = (
    Topic("plant/state", PlantState, ("plant",), (*_STATE_READERS, "recorder"), "plant", "the plant's state"),
    Topic("sensor/force", ForceSample, ("sensor",), ("impedance", "recorder"), "plant", "filtered hand force"),
    Topic("supervisor/damping", DampingCommand, ("supervisor",), ("impedance", "recorder"), "plant", "B_c, B_j"),
    Topic("setpoint", JointSetpoint, ("impedance", "replay"), ("position", "recorder"), "plant", "joint setpoint"),
    Topic("position/command", MotorCommand, ("position",), ("plant", "recorder"), "plant", "joint torques"),
    Topic("operator/hand", HandCommand, ("operator",), ("plant", "recorder"), "plant", "simulated hand"),
    Topic("events/{service}", Event, _ALL, ("recorder",), "event", "what each service reports"),
)


def _expand(t: Topic, service: str) -> str:
    return t.key.replace("{service}", service)


def publications(service: str) -> list[str]:
    """The keys (below ``leadthrough/<robot>/``) ``service`` publishes."""
    return [_expand(t, service) for t in TOPICS if service in t.publishers]


def subscriptions(service: str) -> list[str]:
    """The keys (below ``leadthrough/<robot>/``) ``service`` subscribes (``{service}`` expanded
    for every publisher)."""
    out: list[str] = []
    for t in TOPICS:
        if service in t.subscribers:
            out += sorted({_expand(t, p) for p in t.publishers})
    return out
