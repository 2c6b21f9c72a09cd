"""The gateway's link and the board emulator over real UDP sockets on 127.0.0.1 (real processes)."""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from contracts import board as P  # noqa: N812
from leadthrough.board_emulator.emulator import EmulatorProcess, running_emulator
from leadthrough.sandbox import isolated_deploy
from services.common.config import DEPLOY_DIR
from services.common.deploy import load_deploy
from services.common.robot import load_robot
from services.plant.board import BoardPlant
from services.plant.board_link import BoardClient, board_key, parse_address

WATCHDOG = 0.010  # s of board time


@pytest.fixture(scope="module")
def key_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("board") / "board.key"
    board_key(path, create=True)
    return path


@pytest.fixture(scope="module")
def lockstep_emu(key_file: Path) -> Iterator[EmulatorProcess]:
    with running_emulator(lockstep=True, lockstep_timeout=1.0, key_file=key_file) as emu:
        yield emu


def _client(emu: EmulatorProcess, key_file: Path) -> BoardClient:
    """A gateway link with an open session (HELLO until the WELCOME, as the gateway does)."""
    c = BoardClient(emu.address, 2, board_key(key_file, create=False))
    for _ in range(20):
        c.hello()
        c.receive(0.1)
        if c.session is not None:
            return c
    c.close()
    raise AssertionError("the emulator offers no session")


def _sync(c: BoardClient) -> P.StateFrame:
    """As the gateway does: sync requests every 0.1 s until the board answers (UDP may drop one)."""
    for _ in range(20):
        c.send_command(P.NO_ACK, (0, 0), False, True)
        f = c.receive(0.1)
        if f is not None:
            return f
    raise AssertionError("the emulator does not answer")


def _guide(c: BoardClient, f: P.StateFrame, n: int, dac: tuple[int, int] = (500, -200)) -> P.StateFrame:
    """n lockstep cycles with the motors on and the hand engaged."""
    for _ in range(n):
        c.send_hand(f.seq, True, (0.4, 0.3), (0.0, 0.0))
        seq = c.send_command(f.seq, dac, True, False)
        g = c.receive(1.0)
        assert g is not None and g.cmd_ack == seq and g.seq == f.seq + 1
        f = g
    return f


def test_lockstep_one_cycle_per_command(lockstep_emu: EmulatorProcess, key_file: Path) -> None:
    c = _client(lockstep_emu, key_file)
    try:
        f0 = _sync(c)
        c.send_command(P.NO_ACK, (0, 0), False, True)  # a sync request does not step: the same state again
        assert c.receive(0.1) is None and c.receiver.rejected["duplicate"] == 1
        f = _guide(c, f0, 50)
        assert f.time_us - f0.time_us == 50_000
        assert f.status & P.ST_ENABLED and f.status & P.ST_ENABLING and not f.status & P.ST_BRAKE
        # a retransmission (answers the previous state) gets the current state again, no step
        c.send_command(f.seq - 1, (0, 0), True, False)
        g = c.receive(0.1)
        assert g is None  # the same frame again: the gateway drops it as a duplicate
        assert c.receiver.rejected["duplicate"] == 2
        # a command for a state the board has not sent steps nothing
        c.send_command(f.seq + 5, (0, 0), True, False)
        assert c.receive(0.1) is None
        # a stale duplicate command sequence is refused by the board: nothing happens
        raw = P.encode(P.CommandFrame(c.cmd_seq - 1, f.seq, P.CMD_ENABLE, (0, 0)), c.key, c.session or 0)
        c.sock.send(raw)
        assert c.receive(0.1) is None
        assert _guide(c, f, 1).seq == f.seq + 1
    finally:
        c.close()


def test_emulator_survives_garbage(lockstep_emu: EmulatorProcess, key_file: Path) -> None:
    rng = os.urandom
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for i in range(300):
            s.sendto(rng(i % 70), parse_address(lockstep_emu.address))
        good = P.encode(P.CommandFrame(0, 0, 0, (0, 0)), board_key(key_file, create=False), 1)
        for i in range(len(good)):  # every single corrupted byte
            s.sendto(good[:i] + bytes([good[i] ^ 0x5A]) + good[i + 1 :], parse_address(lockstep_emu.address))
    c = _client(lockstep_emu, key_file)
    try:
        f = _sync(c)
        _guide(c, f, 3)
    finally:
        c.close()
    assert lockstep_emu.proc.poll() is None


def _watchdog_after_silence(c: BoardClient, last_ack_seq: int) -> tuple[P.StateFrame, P.StateFrame]:
    """Listen after the last command: the first frame that shows it applied, the first watchdog frame."""
    applied = tripped = None
    deadline = time.monotonic() + 5.0
    while tripped is None and time.monotonic() < deadline:
        f = c.receive(0.5)
        if f is None:
            continue
        if applied is None and f.cmd_ack == last_ack_seq:
            applied = f
        if f.status & P.ST_WATCHDOG:
            tripped = f
    assert applied is not None and tripped is not None
    return applied, tripped


def test_gateway_stops_lockstep_watchdog_within_10ms_board_time(lockstep_emu: EmulatorProcess, key_file: Path) -> None:
    c = _client(lockstep_emu, key_file)
    try:
        f = _guide(c, _sync(c), 20)
        applied, tripped = _watchdog_after_silence(c, f.cmd_ack)  # the gateway stopped after f
        assert not tripped.status & P.ST_ENABLED and tripped.status & P.ST_BRAKE
        # motors off from the cycle starting at tripped - 1 ms; the last command arrived 1 ms before `applied`
        off_at = (tripped.time_us - 1000) * 1e-6
        arrived = (applied.time_us - 1000) * 1e-6
        assert off_at - arrived <= WATCHDOG + 1e-9
        # fresh commands clear the watchdog (the board is on its own clock now, answer its newest state)
        g = c.drain() or c.receive(0.5)
        assert g is not None
        seq = c.send_command(g.seq, (0, 0), True, False)
        h = None
        for _ in range(200):
            h = c.receive(0.5)
            if h is None or h.cmd_ack == seq:
                break
        assert h is not None and not h.status & P.ST_WATCHDOG and h.status & P.ST_ENABLED
    finally:
        c.close()


def test_gateway_stops_realtime_watchdog_and_estop(key_file: Path) -> None:
    with running_emulator(lockstep=False, key_file=key_file) as emu:
        c = _client(emu, key_file)
        try:
            f = _sync(c)
            ack = 0
            for _ in range(100):  # 100 ms of commands answering the newest state
                g = c.drain() or c.receive(0.01)
                f = g or f
                ack = c.send_command(f.seq, (100, 100), True, False)
                time.sleep(0.001)
            applied, tripped = _watchdog_after_silence(c, ack)
            assert not tripped.status & P.ST_ENABLED
            assert (tripped.time_us - 1000) - (applied.time_us - 1000) <= WATCHDOG * 1e6
            assert emu.wait_for("watchdog: no valid command since", 2.0)

            # e-stop: pressed -> off; released -> still off until a command with enable clear
            def newest(enable: bool, cycles: int = 20) -> P.StateFrame:
                last = None
                for _ in range(cycles):
                    g = c.drain() or c.receive(0.05)
                    last = g or last
                    if last is not None:
                        c.send_command(last.seq, (0, 0), enable, False)
                    time.sleep(0.002)
                assert last is not None
                return last

            assert newest(True).status & P.ST_ENABLED
            emu.estop(True)
            assert emu.wait_for("e-stop pressed", 2.0)
            s = newest(True)
            assert s.status & P.ST_ESTOP and not s.status & P.ST_ENABLED and s.status & P.ST_BRAKE
            emu.estop(False)
            assert emu.wait_for("e-stop released", 2.0)
            assert not newest(True).status & P.ST_ENABLED  # latched
            newest(False)
            s = newest(True)
            assert s.status & P.ST_ENABLED and not s.status & P.ST_ESTOP
            # the ESTOP frame does the same over UDP: the gateway's press, then its fresh release
            assert c.send_estop(True) == 0
            assert newest(True).status & P.ST_ESTOP
            assert c.send_estop(False) == 1
            deadline = time.monotonic() + 2.0
            while sum("e-stop released" in ln for ln in emu.lines) < 2:  # the signal's, then the frame's
                assert time.monotonic() < deadline, emu.lines[-5:]
                time.sleep(0.01)
            assert newest(True).status & P.ST_ESTOP  # released, still latched
            newest(False)
            assert newest(True).status & P.ST_ENABLED
        finally:
            c.close()


def test_realtime_gateway_starts_from_the_newest_frame(tmp_path: Path) -> None:
    """The plant node waits for the other services after the gateway synced; in realtime the
    board streams meanwhile, so the loop's first reading must be the newest frame, not the
    start-up one (a CI run began 0.27 s behind the board, and the nodes' run clocks then
    dropped every later state as "time ahead")."""
    key = tmp_path / "keys" / "board.key"
    with running_emulator(DEPLOY_DIR / "single-host-board.yaml", lockstep=False, key_file=key) as emu:
        path = isolated_deploy(
            DEPLOY_DIR / "single-host-board.yaml",
            tmp_path,
            mode="realtime",
            overrides={"board": {"address": emu.address}},
        )
        loaded = load_deploy(path)
        said: list[str] = []
        plant = BoardPlant(loaded, load_robot(loaded.robot_path), 0.001, lambda *a, **k: None, said.append)
        try:
            synced = plant.reading().t  # the start-up frame's board time [s] (nothing newer yet)
            time.sleep(0.4)  # the node's start-up waits
            first = plant.reading().t
            assert first - synced >= 0.35, (synced, first)
            assert plant.reading().t - first < 0.05  # and the next one is fresh too
        finally:
            plant.close()
