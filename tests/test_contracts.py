"""Message contracts: validation, the schemas on disk, key expressions."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from contracts import MESSAGES, JointSetpoint, Keys, MotorCommand, PlantState, decode
from contracts.schemas_export import SCHEMA_DIR, export_schemas, schema_text
from leadthrough.cli import main


def _state(**kw: object) -> PlantState:
    base: dict[str, object] = {
        "seq": 3,
        "time": 0.003,
        "q": [0.1, 0.2],
        "qd": [0.0, 0.0],
        "force_raw": (1.0, 2.0),
        "source": "fmu",
    }
    base.update(kw)
    return PlantState.model_validate(base)


def test_round_trip() -> None:
    s = _state()
    assert decode(PlantState, s.model_dump_json(), dof=2) == s
    assert decode(PlantState, s.model_dump_json().encode()).seq == 3


def test_nan_and_inf_rejected_with_clear_error() -> None:
    with pytest.raises(ValidationError, match="finite number"):
        _state(q=[float("nan"), 0.0])
    with pytest.raises(ValidationError, match="finite number"):
        decode(MotorCommand, '{"seq": 1, "time": 0, "torque": [Infinity, 0], "enable": true}')


def test_vector_lengths_checked_against_dof() -> None:
    payload = _state(q=[0.1, 0.2, 0.3], qd=[0.0, 0.0, 0.0]).model_dump_json()
    with pytest.raises(ValidationError, match="robot has 2 joints"):
        decode(PlantState, payload, dof=2)
    with pytest.raises(ValidationError, match="differ in length"):
        JointSetpoint(seq=0, time=0.0, source_time=0.0, q_des=[0.0, 0.0], qd_des=[0.0])


def test_schema_version_and_extra_fields() -> None:
    with pytest.raises(ValidationError):
        decode(MotorCommand, '{"schema_version": 2, "seq": 1, "time": 0, "torque": [0, 0], "enable": true}')
    with pytest.raises(ValidationError, match="Extra inputs"):
        decode(MotorCommand, '{"seq": 1, "time": 0, "torque": [0, 0], "enable": true, "x": 1}')


def test_committed_schemas_match_models() -> None:
    for name in MESSAGES:
        path = SCHEMA_DIR / f"{name}.schema.json"
        assert path.is_file(), f"{path} missing: run `leadthrough contracts export contracts/schemas`"
        assert path.read_text(encoding="utf-8") == schema_text(name), f"{path} drifted from the model"
    assert sorted(p.name for p in SCHEMA_DIR.glob("*.schema.json")) == sorted(f"{n}.schema.json" for n in MESSAGES)


def test_export_command(tmp_path: Path) -> None:
    assert main(["contracts", "export", str(tmp_path)]) == 0
    assert {p.name for p in tmp_path.iterdir()} == {p.name for p in export_schemas(tmp_path)}


def test_keys() -> None:
    k = Keys("fum_scara")
    assert k.plant_state == "leadthrough/fum_scara/plant/state/*"
    assert k.plant_state_chain == "leadthrough/fum_scara/plant/state/chain"
    assert k.setpoint == "leadthrough/fum_scara/setpoint"
    assert k.events("sensor") == "leadthrough/fum_scara/events/sensor"
    assert k.alive("plant") == "leadthrough/fum_scara/alive/plant"
    assert k.everything == "leadthrough/fum_scara/**"
    with pytest.raises(ValueError, match="letters"):
        Keys("bad/name")


def test_built_equals_the_validated_message() -> None:
    """``built`` (the loops' unvalidated construction) gives the message the constructor would:
    the same fields in the same order, the same JSON, defaults filled; and it refuses a missing
    or unknown field instead of publishing half a message."""
    from contracts import Applied, PlantStatus, PlantTruth, built

    status = {"enabled": True, "brake": False, "enabling": True, "deadline_misses": 3}
    applied = {"seq": 6, "torque": [1.5, -0.5], "enable": True, "brake": False, "setpoint_age": 0.012}
    truth = {"ee": (0.4, 0.1), "contact_force": (2.0, -1.0), "qd": [0.1, 0.2]}
    state = {"epoch": 9, "seq": 7, "time": 0.007, "q": [0.1, 0.2], "qd": [0.0, 0.3], "force_raw": (1.0, 2.0)}
    validated = PlantState(
        **state, source="fmu", status=PlantStatus(**status), applied=Applied(**applied), truth=PlantTruth(**truth)
    )
    fast = built(
        PlantState,
        **state,
        source="fmu",
        status=built(PlantStatus, **status),
        applied=built(Applied, **applied),
        truth=built(PlantTruth, **truth),
    )
    assert fast == validated
    assert fast.model_dump_json() == validated.model_dump_json()
    assert decode(PlantState, fast.model_dump_json(), dof=2) == validated
    cmd = {"epoch": 1, "seq": 2, "time": 0.002, "torque": [0.5, 0.25], "enable": True}
    assert built(MotorCommand, **cmd).model_dump_json() == MotorCommand(**cmd).model_dump_json()
    with pytest.raises(TypeError, match=r"missing \['enable', 'time', 'torque'\]"):
        built(MotorCommand, seq=1)
    with pytest.raises(TypeError, match=r"unknown fields \['torques'\]"):
        built(MotorCommand, **cmd, torques=[0.0, 0.0])


def test_senders_and_tokens_are_named_by_their_keys() -> None:
    k = Keys("fum_scara")
    assert k.alive_of("leadthrough/fum_scara/alive/plant") == "plant"
    assert k.alive_of("leadthrough/other/alive/plant") is None  # another robot's
    assert k.alive_of("leadthrough/fum_scara/alive/evil") is None  # no such service
    assert k.sender_of("leadthrough/fum_scara/events/sensor") == "sensor"
    assert k.sender_of("leadthrough/fum_scara/stats/recorder") == "recorder"
    assert k.sender_of("leadthrough/fum_scara/sensor/force") is None  # no per-service stream
    assert k.sender_of("leadthrough/other/events/sensor") is None
