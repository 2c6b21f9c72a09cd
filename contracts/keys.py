"""Zenoh key expressions of one robot's bus: ``leadthrough/<robot>/<topic key>``.

The topic keys come from the message graph (:mod:`contracts.graph`); this turns them into full
key expressions for a robot.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import overload

from contracts.graph import SERVICES, TOPICS, topic

_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")


class _Declared:
    """A :class:`Keys` attribute: the full key of the declared topic ``key`` (one of no
    service), read as ``keys.force``."""

    def __init__(self, key: str) -> None:
        self.key = key

    @overload
    def __get__(self, keys: None, owner: type[Keys]) -> _Declared: ...

    @overload
    def __get__(self, keys: Keys, owner: type[Keys]) -> str: ...

    def __get__(self, keys: Keys | None, owner: type[Keys]) -> _Declared | str:
        return self if keys is None else keys.of(self.key)


@dataclass(frozen=True)
class Keys:
    """All key expressions of one robot's bus."""

    robot: str
    prefix: str = "leadthrough"

    def __post_init__(self) -> None:
        for what, v in (("robot", self.robot), ("prefix", self.prefix)):
            if not _NAME.match(v):
                raise ValueError(f"{what} name {v!r} may use only letters, digits, '_' and '-'")

    @property
    def root(self) -> str:
        """``leadthrough/<robot>``."""
        return f"{self.prefix}/{self.robot}"

    def of(self, key: str, service: str = "") -> str:
        """The full key of declared topic ``key`` (of ``service``, for per-service topics)."""
        return f"{self.root}/{topic(key).key_of(service)}"

    def topic_of(self, full_key: str) -> str:
        """The topic key (below the root) of a full key expression."""
        return full_key[len(self.root) + 1 :] if full_key.startswith(self.root + "/") else full_key

    def sender_of(self, full_key: str) -> str | None:
        """The service whose own stream ``full_key`` is (``.../events/plant`` -> ``plant``), or
        None if it is no per-service topic of a declared service. The ACL lets only that
        service's certificate put on it: this, not a payload's field, says who sent a message."""
        rel = self.topic_of(full_key)
        if rel == full_key:
            return None
        head, _, name = rel.rpartition("/")
        for t in TOPICS:
            if t.per_service and t.key == f"{head}/{{service}}" and name in SERVICES and name in t.publishers:
                return name
        return None

    @property
    def plant_state(self) -> str:
        """Every PlantState (``plant/state/*``): what the servo consumers subscribe to."""
        return f"{self.root}/plant/state/*"

    #: PlantState at the servo cycles that are not chain ticks.
    plant_state_servo = _Declared("plant/state/servo")
    #: PlantState at the chain's ticks (the hand chain's clock).
    plant_state_chain = _Declared("plant/state/chain")
    #: ForceSample, published by the sensor service.
    force = _Declared("sensor/force")
    #: DampingCommand, published by the supervisor.
    damping = _Declared("supervisor/damping")
    #: JointSetpoint, published by the impedance service and the replay (the mode says which).
    setpoint = _Declared("setpoint")
    #: MotorCommand, published by the position controller.
    command = _Declared("position/command")
    #: HandCommand, published by the simulated operator.
    hand = _Declared("operator/hand")

    def events(self, service: str) -> str:
        """Event stream of one service."""
        return self.of("events/{service}", service)

    def stats(self, service: str) -> str:
        """Loop statistics of one service."""
        return self.of("stats/{service}", service)

    def alive(self, service: str) -> str:
        """Liveliness token of one service."""
        return f"{self.root}/alive/{service}"

    def alive_of(self, full_key: str) -> str | None:
        """The service whose liveliness token ``full_key`` is (``.../alive/plant`` -> ``plant``),
        or None if it is none of a declared service of this robot."""
        head, _, name = full_key.rpartition("/")
        return name if head == f"{self.root}/alive" and name in SERVICES else None

    @property
    def all_alive(self) -> str:
        """Every service's liveliness token."""
        return f"{self.root}/alive/*"

    @property
    def everything(self) -> str:
        """Every key of this robot."""
        return f"{self.root}/**"
