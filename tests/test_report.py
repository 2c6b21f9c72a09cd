"""``leadthrough report`` on a short real run (the console scripts, real processes, real Zenoh)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from leadthrough.sandbox import isolated_deploy
from services.common.deploy import DEFAULT_DEPLOY

ROOT = Path(__file__).resolve().parents[1]
EXE = Path(sys.executable).with_name("leadthrough")

SHORT = """
name: short_guide
q0_deg: [0.0, 68.75]
duration: 2.2
start_delay: 0.4
hand_speed: 0.1
hold: 0.2
waypoints: [[0.05, 0.05], [0.0, 0.08]]
"""


def _run(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(EXE), *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout, check=False)


@pytest.fixture(scope="module")
def taught(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("report")
    sc = tmp / "short.yaml"
    sc.write_text(SHORT)
    deploy = isolated_deploy(DEFAULT_DEPLOY, tmp)
    out = tmp / "short.mcap"
    r = _run("teach", "--out", str(out), "--scenario", str(sc), "--deploy", str(deploy))
    assert r.returncode == 0, r.stderr
    assert "taught path" in r.stdout
    return out


def test_report_of_a_guiding_run(taught: Path, tmp_path: Path) -> None:
    r = _run("report", str(taught), "--out", str(tmp_path), "--title", "Short guide", timeout=90)
    assert r.returncode == 0, r.stderr
    names = {"force", "position", "joints", "kappa", "damping", "workspace", "supervisor"}
    for n in names:
        png = tmp_path / f"{n}.png"
        assert png.is_file(), n
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert 5_000 < png.stat().st_size < 200_000
    index = (tmp_path / "index.md").read_text()
    assert index.startswith("# Short guide")
    for n in names:
        assert f"]({n}.png)" in index
    assert "plant cycles" in index and "minimum kappa" in index


def test_report_of_a_replay_with_its_reference(taught: Path, tmp_path: Path) -> None:
    deploy = isolated_deploy(DEFAULT_DEPLOY, tmp_path / "d")
    rep = tmp_path / "replay.mcap"
    summary = tmp_path / "summary.json"
    args = ["--out", str(rep), "--speed", "2", "--deploy", str(deploy), "--summary", str(summary)]
    r = _run("replay", str(taught), *args)
    assert r.returncode == 0, r.stderr
    assert '"path_rms_error_mm"' in r.stdout and summary.is_file()
    out = tmp_path / "rep"
    r = _run("report", str(rep), "--out", str(out), "--reference", str(taught), "--summary", str(summary))
    assert r.returncode == 0, r.stderr
    assert (out / "tracking.png").is_file() and (out / "path.png").is_file()
    assert "replay.path_rms_error_mm" in (out / "index.md").read_text()


def test_report_of_a_missing_file(tmp_path: Path) -> None:
    r = _run("report", str(tmp_path / "nope.mcap"), "--out", str(tmp_path))
    assert r.returncode == 2 and "no such file" in r.stderr


def test_teach_writes_its_figures_by_default(taught: Path) -> None:
    index = taught.with_suffix("") / "index.md"
    assert index.is_file() and "](supervisor.png)" in index.read_text()


def test_baseline_damping_is_drawn_as_not_applied_and_the_overlay(taught: Path, tmp_path: Path) -> None:
    from leadthrough.report.build import make_report, overlay_report, recorded_supervised

    assert recorded_supervised(taught) is True  # the impedance said so in its loop statistics
    sup = make_report(taught, tmp_path / "sup", only=("damping",))
    base = make_report(taught, tmp_path / "base", only=("damping",), supervised=False)
    a, b = sup.figures["damping"].read_bytes(), base.figures["damping"].read_bytes()
    assert a != b  # the baseline's damping is drawn differently (dashed, grey, labelled "not applied")
    png = overlay_report(taught, taught, tmp_path)
    assert png.name == "overlay.png" and png.stat().st_size > 5_000
