"""Message contracts: the one source of truth for what the services exchange.

``contracts.messages`` holds the pydantic models, ``contracts.keys`` the Zenoh key
expressions, ``contracts.schemas/`` the exported JSON Schemas (checked in; a test fails
when they drift from the models).
"""

from contracts.keys import Keys
from contracts.messages import (
    MESSAGES,
    SCHEMA_VERSION,
    Applied,
    DampingCommand,
    Event,
    ForceSample,
    HandCommand,
    InputStats,
    JointSetpoint,
    LoopStats,
    Message,
    MotorCommand,
    PlantState,
    PlantStatus,
    PlantTrace,
    PlantTruth,
    built,
    decode,
)

__all__ = [
    "MESSAGES",
    "SCHEMA_VERSION",
    "Applied",
    "DampingCommand",
    "Event",
    "ForceSample",
    "HandCommand",
    "InputStats",
    "JointSetpoint",
    "Keys",
    "LoopStats",
    "Message",
    "MotorCommand",
    "PlantState",
    "PlantStatus",
    "PlantTrace",
    "PlantTruth",
    "built",
    "decode",
]
