"""The whole distributed system with the board plant against the emulator (real processes, Zenoh,
UDP and FMU): `leadthrough up deploy/single-host-board.yaml`, compared with the FMU plant's run.

Tolerance (the encoder/DAC/ADC quantisation, docs/board-protocol.md): the board run starts
bit-identical to the FMU run (same FMU, seed, start pose; encoder angles survive counts exactly);
then the DAC (1-2 mN*m) and force ADC (<= 4.05 mN) rounding move the arm by at most a few encoder
counts. Asserted per cycle: joint angles within 3 encoder counts; raw force within 20 mN (4.05
mN ADC + the hand spring, 1000 N/m, over 3 counts of tool motion); motor torque within 1 N*m (the
position PID's derivative gain turns one encoder count in one cycle into ~0.4 N*m).

Only the cycles before the chain's first wall-clock fallback are compared: in lockstep the
impedance and position services still fall back after 50 ms of wall time without an input
("damping k missing: stopping"), which on a loaded 2-core machine makes two FMU runs differ as
well; the test requires at least 300 clean cycles.
"""

from __future__ import annotations

import math
import os
import re
import signal
import time
from pathlib import Path
from typing import Any

import pytest

from leadthrough.board_emulator.emulator import running_emulator
from leadthrough.sandbox import isolated_deploy, start_up
from services.common.config import DEPLOY_DIR as DEPLOY
from services.common.robot import load_robot
from tests.svc_util import events, load_run

pytestmark = pytest.mark.slow
DURATION = 2.0
N = round(DURATION * 1000)
Q_COUNTS, F_TOL, TAU_TOL, MIN_CLEAN = 3, 0.020, 1.0, 300


def _up(deploy: Path, tmp: Path, name: str, *extra: str) -> dict[str, Any]:
    rec = tmp / f"{name}.mcap"
    run = start_up(deploy, "--duration", str(DURATION), "--record", str(rec), "--state-dir", str(tmp / name), *extra)
    try:
        code = run.wait(180)
    finally:
        run.kill_all()
    assert code == 0, run.text
    return load_run(rec)


FALLBACK = ("watchdog", "deadline_miss", "fault")  # after these the run is no longer the clean chain


def _first_fallback(run: dict[str, Any]) -> int:
    return min((int(e["seq"]) for e in events(run) if e["kind"] in FALLBACK), default=N)


def _said(run: dict[str, Any]) -> list[tuple[str, str, float, str]]:
    """(service, kind, time, detail) of the fallbacks and dropped messages: why a run fell back."""
    why = [e for e in events(run) if e["kind"] in (*FALLBACK, "invalid_input")]
    return [(e["service"], e["kind"], e["time"], e["detail"]) for e in why]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], dict[str, Any]]:
    tmp = tmp_path_factory.mktemp("board")
    fmu = _up(isolated_deploy(DEPLOY / "single-host.yaml", tmp), tmp, "fmu")
    key = tmp / "keys" / "board.key"  # the deploy copy's board.key_file
    with running_emulator(DEPLOY / "single-host-board.yaml", lockstep=True, key_file=key) as emu:
        deploy = isolated_deploy(DEPLOY / "single-host-board.yaml", tmp, overrides={"board": {"address": emu.address}})
        board = _up(deploy, tmp, "board")
    return fmu, board


def test_board_run_is_complete_and_clean(runs: tuple[dict[str, Any], dict[str, Any]]) -> None:
    _, board = runs
    states = board["plant/state"]
    assert sorted(states) == list(range(N + 1))
    assert all(s["source"] == "board" for s in states.values())
    assert states[N]["time"] == pytest.approx(DURATION, abs=1e-9)  # the board's clock: 2000 cycles of 1 ms
    assert any(s["status"]["enabling"] and s["status"]["enabled"] for s in states.values())
    board_events = [e for e in events(board) if "board:" in e.get("detail", "")]
    assert board_events == []  # no rejected, lost or retransmitted frame on the link


def test_board_run_matches_the_fmu_run(runs: tuple[dict[str, Any], dict[str, Any]]) -> None:
    fmu, board = runs
    end = min(_first_fallback(fmu), _first_fallback(board))
    assert end >= MIN_CLEAN, (
        f"the chain fell back at cycle {end}: too early to compare (fmu: {_said(fmu)}; board: {_said(board)})"
    )
    robot = load_robot()
    quantum = [2 * math.pi / (j.motor.encoder_counts_per_rev * j.motor.gear_ratio) for j in robot.joints]
    sa, sb = fmu["plant/state"], board["plant/state"]
    # what each plant applied (the command of the cycle before, echoed in the state)
    ca = {k: s["applied"] for k, s in sa.items()}
    cb = {k: s["applied"] for k, s in sb.items()}
    worst_q = [0.0, 0.0]
    worst_f = worst_t = 0.0
    for k in range(end):
        for j in range(2):
            worst_q[j] = max(worst_q[j], abs(sa[k]["q"][j] - sb[k]["q"][j]) / quantum[j])
            worst_f = max(worst_f, abs(sa[k]["force_raw"][j] - sb[k]["force_raw"][j]))
            worst_t = max(worst_t, abs(ca[k]["torque"][j] - cb[k]["torque"][j]))
    worst_ee = worst_contact = 0.0
    for k in range(end):  # the emulator's simulation truth (what the reactive operator feels)
        ta, tb = sa[k]["truth"], sb[k]["truth"]
        worst_ee = max(worst_ee, *(abs(x - y) for x, y in zip(ta["ee"], tb["ee"], strict=True)))
        worst_contact = max(
            worst_contact, *(abs(x - y) for x, y in zip(ta["contact_force"], tb["contact_force"], strict=True))
        )
    reach = sum(link.length for link in robot.links)
    assert worst_ee <= Q_COUNTS * max(quantum) * reach, f"tool point differs by {worst_ee * 1e6:.1f} um"
    assert worst_contact <= F_TOL, f"contact force differs by {worst_contact * 1000:.2f} mN"
    assert sa[0]["q"] == sb[0]["q"]  # bit-identical start through the encoder counts
    assert max(worst_q) <= Q_COUNTS + 1e-6, f"joint angles differ by {worst_q} counts over {end} cycles"
    assert worst_f <= F_TOL, f"raw force differs by {worst_f * 1000:.2f} mN"
    assert worst_t <= TAU_TOL, f"torque differs by {worst_t:.3f} N*m"
    moved = max(abs(sb[end - 1]["q"][j] - sb[0]["q"][j]) / quantum[j] for j in range(2))
    assert moved > 100 * Q_COUNTS  # the comparison covers real guiding, not a resting arm


WATCHDOG_LINE = re.compile(
    r"no valid command since board time ([0-9.]+) s; motors disabled, brake on at board time ([0-9.]+) s"
)


def test_killing_the_gateway_disables_the_motors_within_10ms(tmp_path: Path) -> None:
    """Realtime: SIGKILL the plant service (the gateway) while guiding; the emulator's watchdog
    turns the motors off within 10 ms of board time; the restarted gateway takes over."""
    key = tmp_path / "keys" / "board.key"  # the deploy copy's board.key_file
    with running_emulator(DEPLOY / "single-host-board.yaml", lockstep=False, key_file=key) as emu:
        deploy = isolated_deploy(
            DEPLOY / "single-host-board.yaml", tmp_path, mode="realtime", overrides={"board": {"address": emu.address}}
        )
        run = start_up(deploy, "--duration", "0", "--state-dir", str(tmp_path / "state"))
        try:
            assert emu.wait_for("motors on by command", 90), run.text
            time.sleep(1.5)  # guiding on the board's clock
            # (a loaded machine may stall the realtime gateway > 10 ms now and then: the board's
            # watchdog trips and clears; only the trip after the kill counts)
            before = len(emu.lines)
            os.kill(run.pids["plant"][0], signal.SIGKILL)
            deadline = time.monotonic() + 5.0
            m = None
            while m is None and time.monotonic() < deadline:
                m = next((m for ln in emu.lines[before:] if (m := WATCHDOG_LINE.search(ln))), None)
                time.sleep(0.01)
            assert m is not None, "\n".join(emu.lines)
            last_command, off = float(m.group(1)), float(m.group(2))
            assert 0 < off - last_command <= 0.010 + 1e-9
            # the launcher restarts the gateway, which syncs from a new port and clears the watchdog
            assert run.wait_for("restart 1", 10.0)
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and sum("gateway at" in ln for ln in emu.lines) < 2:
                time.sleep(0.1)
            assert sum("gateway at" in ln for ln in emu.lines) >= 2
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and not any("watchdog cleared" in ln for ln in emu.lines[before:]):
                time.sleep(0.1)
            assert any("watchdog cleared" in ln for ln in emu.lines[before:])
        finally:
            run.kill_all()
