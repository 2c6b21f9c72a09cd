"""The service registry and the message graph: who publishes what, at which rate, who consumes it.

The one place the bus is declared. The nodes subscribe and publish through it (a node may use
only the topics it is declared on), the recorder records what it says, the analysis and the
benchmarks count by it, the launcher checks deploy files against it, and the access-control
lists are generated from it.

Rates: ``servo`` is the plant rate (1 kHz: plant <-> position), ``chain`` the hand-guiding
chain's own rate (``rates.chain`` of the deploy file: sensor, supervisor, impedance, operator,
replay), ``event`` sporadic, ``stats`` about 1 Hz. ``recorded``: the recorder stores it (the servo
state reaches it batched as ``plant/trace``; motor commands as what the plant applied).

The plant publishes its state on ``plant/state/servo`` every cycle except on the chain's ticks
(every ``plant / chain``-th cycle), where it publishes on ``plant/state/chain`` instead. The
servo consumers subscribe to ``plant/state/*`` and get every cycle; the chain consumers
subscribe to ``plant/state/chain`` alone and get their own rate, with no message sent twice.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

#: Every service, in launch order. ``replay`` is started per run by ``leadthrough replay`` and
#: the position-tracking experiment (and by the pendant), ``pendant`` by ``leadthrough pendant``
#: (the web teach pendant, a bus client beside a running system): neither is placed on a host by
#: a deploy file.
ServiceName = Literal[
    "recorder", "sensor", "supervisor", "impedance", "position", "operator", "replay", "plant", "pendant"
]
SERVICES: tuple[ServiceName, ...] = get_args(ServiceName)
#: Services a deploy file must place on some host.
REQUIRED: tuple[ServiceName, ...] = ("sensor", "supervisor", "impedance", "position", "plant")
#: Services a deploy file may place on a host.
PLACEABLE: tuple[ServiceName, ...] = tuple(s for s in SERVICES if s not in ("replay", "pendant"))
#: Services whose process must shut down cleanly when the launcher dies (the recorder finishes
#: its file, the plant tells the board motors off); every other process holds nothing worth saving.
CLEAN_EXIT: tuple[ServiceName, ...] = ("recorder", "plant")

Rate = Literal["servo", "chain", "event", "stats"]


@dataclass(frozen=True)
class Embedded:
    """A service's loop run inside another service's process instead of a process of its own.

    ``host``'s node gets the loop as its ``serve(node, opts, servo=...)`` argument; ``loop``
    (``module:attribute``) makes it from the host's node and run options; ``replaces`` is the
    service whose work it does, which then has no process of its own.
    """

    host: ServiceName
    replaces: ServiceName
    loop: str


#: By the deploy file's ``servo`` placement: the servo loop that runs inside another service's
#: process (``servo: process``, not listed: the position controller is its own process).
SERVO_PLACEMENT: dict[str, Embedded] = {
    "in_plant": Embedded("plant", "position", "services.position.loop:PositionLoop"),
}


@dataclass(frozen=True)
class Topic:
    """One message stream: its key below ``leadthrough/<robot>/`` (``{service}``: one per
    service), the contracts message it carries, who publishes it, who consumes it, its rate."""

    key: str
    message: str
    publishers: tuple[ServiceName, ...]
    subscribers: tuple[ServiceName, ...]
    rate: Rate
    doc: str
    recorded: bool = True

    @property
    def per_service(self) -> bool:
        """One stream per publishing service (``events/{service}``)."""
        return "{service}" in self.key

    def key_of(self, service: str) -> str:
        """The key of ``service``'s own stream (per-service topics), else the topic's key."""
        return self.key.format(service=service) if self.per_service else self.key


TOPICS: tuple[Topic, ...] = (
    Topic(
        "plant/state/servo",
        "PlantState",
        ("plant",),
        ("position",),
        "servo",
        "State k at every servo cycle that is not a chain tick.",
        recorded=False,
    ),
    Topic(
        "plant/state/chain",
        "PlantState",
        ("plant",),
        ("position", "sensor", "supervisor", "operator", "replay", "pendant"),
        "chain",
        "State k at the chain's ticks: the hand chain's clock.",
        recorded=False,
    ),
    Topic(
        "plant/trace",
        "PlantTrace",
        ("plant",),
        ("recorder",),
        "chain",
        "Every state of the last chain period, in one message: the recording gets all 1 kHz "
        "states for the cost of one message per tick (recorded as plant/state, one per cycle).",
    ),
    Topic(
        "position/command",
        "MotorCommand",
        ("position",),
        ("plant",),
        "servo",
        "Torques answering state k; the plant echoes what it applied in its next state.",
        recorded=False,
    ),
    Topic(
        "sensor/force",
        "ForceSample",
        ("sensor",),
        ("impedance", "operator", "recorder", "pendant"),
        "chain",
        "Tared, filtered base-frame force with the pose and switch it was measured at.",
    ),
    Topic(
        "supervisor/damping",
        "DampingCommand",
        ("supervisor",),
        ("impedance", "recorder", "pendant"),
        "chain",
        "Fuzzy damping B_c, B_j and the dexterity.",
    ),
    Topic(
        "setpoint",
        "JointSetpoint",
        ("impedance", "replay"),
        ("position", "plant", "recorder", "pendant"),
        "chain",
        "Where the arm should be at the setpoint's time; the mode says who drives (the plant "
        "takes it only with servo: in_plant, when it runs the position controller itself).",
    ),
    Topic(
        "operator/hand",
        "HandCommand",
        ("operator",),
        ("plant", "recorder", "pendant"),
        "chain",
        "The simulated operator's hand anchor (FMU plant and board emulator only).",
    ),
    Topic(
        "events/{service}",
        "Event",
        SERVICES,
        ("recorder", "pendant"),
        "event",
        "Zone entries and exits, watchdogs, faults, rejected inputs.",
    ),
    Topic(
        "stats/{service}",
        "LoopStats",
        SERVICES,
        ("recorder", "pendant"),
        "stats",
        "Each service's loop statistics, about once a second (leadthrough status).",
    ),
    # ------------------------------------------------ the teach pendant's controls (least privilege:
    # it reads the chain's state, force, damping, events and stats, and may only ask for these)
    Topic(
        "pendant/stop",
        "StopRequest",
        ("pendant",),
        ("plant", "recorder"),
        "event",
        "The pendant's stop button: the plant brakes (latched). Only ever makes the robot safer.",
    ),
    Topic(
        "pendant/hand",
        "HandTarget",
        ("pendant",),
        ("operator", "recorder"),
        "event",
        "A person's mouse on the pendant: the simulated hand's target and grip (the enabling "
        "switch), at most 50 Hz; only the simulated operator takes it, so only in simulation.",
    ),
    Topic(
        "pendant/teach",
        "TeachCommand",
        ("pendant",),
        ("recorder",),
        "event",
        "Start or stop recording a taught path (an MCAP beside the run's recording).",
    ),
    Topic(
        "pendant/supervisor",
        "SupervisorMode",
        ("pendant",),
        ("impedance", "recorder"),
        "event",
        "Supervision on or the baseline; the impedance takes it only with a simulated plant, "
        "and only while nobody guides.",
    ),
)

TOPIC_BY_KEY: dict[str, Topic] = {t.key: t for t in TOPICS}


def topic(key: str) -> Topic:
    """The declared topic ``key`` (e.g. ``"sensor/force"``); KeyError names the declared ones."""
    try:
        return TOPIC_BY_KEY[key]
    except KeyError:
        raise KeyError(f"no topic {key!r} in the message graph; topics are {', '.join(TOPIC_BY_KEY)}") from None


def subscriptions(service: str) -> tuple[Topic, ...]:
    """The topics ``service`` consumes."""
    return tuple(t for t in TOPICS if service in t.subscribers)


def publications(service: str) -> tuple[Topic, ...]:
    """The topics ``service`` publishes."""
    return tuple(t for t in TOPICS if service in t.publishers)


def publication_keys(service: str) -> list[str]:
    """The keys (below ``leadthrough/<robot>/``) ``service`` publishes, its own streams expanded."""
    return [t.key_of(service) for t in publications(service)]


def subscription_keys(service: str) -> list[str]:
    """The keys (below ``leadthrough/<robot>/``) ``service`` subscribes (per-service topics
    expanded for every publisher): what the access-control lists allow it."""
    out: list[str] = []
    for t in subscriptions(service):
        out += sorted({t.key_of(p) for p in t.publishers})
    return out
