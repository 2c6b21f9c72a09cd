"""Every experiment of the demo with the board plant against the emulator
(`leadthrough experiment NAME --plant board`) matches the FMU plant's summary.

Tolerance: the board path quantises joint angles to encoder counts (6.3e-6 rad on joint 1,
7.9e-6 rad on joint 2: the FMU output is already quantised the same way), torques to DAC
counts (1-2 mN*m) and force to ADC counts (4 mN). These move the arm by a few encoder counts
at first; near a zone, where the damping and the reactive operator respond to them, the
difference grows, the more the coarser the chain: ~0.02-0.06 deg with the chain at 200 Hz,
up to ~0.16 deg at 100 Hz (joint_limit max |q2| 115.06 vs 115.22 deg; position tracking max
error on joint 2 0.377 vs 0.384 deg). Asserted: angles within 0.25 deg, dexterity within 1e-3,
tracking errors within 0.01 deg, forces and
damping peaks within 5 %, and every count (zone entries, damping events, end-stop contacts)
exactly. (Summary figures are rounded to 0.01 deg.)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from leadthrough.experiments.harness import run_experiment

pytestmark = pytest.mark.slow
ANGLE_TOL, KAPPA_TOL, TRACK_TOL = 0.25, 1e-3, 0.01


def _compare(a: Any, b: Any, key: str = "") -> None:
    if isinstance(a, dict):
        for k in a:
            if k in ("wall_s", "watchdog_events", "deadline_misses", "samples", "guiding_cycles"):
                continue
            _compare(a[k], b[k], f"{key}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), key
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _compare(x, y, f"{key}[{i}]")
    elif isinstance(a, bool | int):
        assert a == b, f"{key}: fmu {a} board {b}"
    elif isinstance(a, float):
        tol = KAPPA_TOL if "kappa" in key else TRACK_TOL if "error" in key else ANGLE_TOL
        if "force" in key or "max_b" in key:
            tol = 0.05 * max(abs(a), 1.0)
        assert abs(a - b) <= tol, f"{key}: fmu {a} board {b} (tolerance {tol})"


@pytest.mark.parametrize("name", ["position_tracking", "singularity", "joint_limit", "stubborn_operator"])
def test_board_plant_matches_fmu_plant(name: str, tmp_path: Path) -> None:
    fmu, _ = run_experiment(name, tmp_path / "fmu", isolate=True)
    board, res = run_experiment(name, tmp_path / "board", isolate=True, plant="board")
    assert "board-emulator" in res.log.read_text()
    print(f"{name}: fmu {fmu}\n{name}: board {board}")
    _compare(fmu, board, name)


def test_board_baseline_keeps_the_hard_layer(tmp_path: Path) -> None:
    """On a board plant `--supervisor off` turns the supervisors off only: the hard layer and the
    safety monitor stay on (no end-stop contact, a warning); `unsafe_baseline: true` gives the
    simulated baseline back (the joint reaches its end stop) and warns that it is unsafe."""
    import yaml

    from services.common.deploy import DEFAULT_DEPLOY

    kept, res = run_experiment("joint_limit", tmp_path / "kept", supervisor=False, isolate=True, plant="board")
    log = res.log.read_text()
    assert "the hard layer and the safety monitor stay on" in log
    assert kept["end_stop_contacts"] == 0, kept
    data = yaml.safe_load(Path(DEFAULT_DEPLOY).read_text())
    data["unsafe_baseline"] = True
    for key in ("robot", "gains"):
        data[key] = str((Path(DEFAULT_DEPLOY).parent / data[key]).resolve())
    unsafe_deploy = tmp_path / "unsafe.yaml"
    unsafe_deploy.write_text(yaml.safe_dump(data))
    off, res = run_experiment(
        "joint_limit", tmp_path / "off", supervisor=False, isolate=True, plant="board", deploy=unsafe_deploy
    )
    assert "unsafe_baseline" in res.log.read_text() and "OFF" in res.log.read_text()
    assert off["end_stop_contacts"] >= 1, off
