"""Attacks on the board link (issue 13) from a foreign UDP socket, against the real emulator process.

An authenticated gateway (it holds the board's key) keeps the arm enabled with zero torque in
lockstep; between its cycles a second socket on the same machine, which has no key but sees
every datagram the gateway sent (as anyone on the cell's network would), tries: commands with
full torque (untagged, wrongly tagged, in the gateway's own session number), replays of the
gateway's commands, hand frames and sync requests, a replayed HELLO, old-session frames after
the gateway opened a new session, a forged e-stop release and reset. Nothing moves the arm (its
encoders do not change by one count), the attacker gets no state frame, each refusal is counted
by the emulator, and an e-stop press from the attacker is honoured (stopping is always allowed).

Issue 24 (finding 5): the gateway's authenticated e-stop release, recorded off the wire and
replayed after the e-stop was pressed again (in its own session, after a re-handshake, after the
board restarted), is refused and counted (``estop_release_refused``); the e-stop stays latched
through the gateway's enable-clear and full-torque commands, and the tool moves < 1 mm.
"""

from __future__ import annotations

import math
import re
import socket
import time
from pathlib import Path

import pytest

from contracts import board as P  # noqa: N812
from leadthrough.board_emulator.emulator import EmulatorProcess, running_emulator
from services.plant.board_link import BoardClient, board_key, parse_address

FULL = (32767, 32767)  # full-scale DAC counts on both joints


class RecordingClient(BoardClient):
    """The real gateway link; it also keeps the bytes it sent (what an eavesdropper sees)."""

    sent: list[bytes]

    def _send(self, data: bytes) -> None:
        self.sent = [*getattr(self, "sent", []), data]
        super()._send(data)


def _open(c: BoardClient) -> None:
    for _ in range(20):
        c.hello()
        c.receive(0.1)
        if c.session is not None:
            return
    raise AssertionError("no session")


def _cycle(c: BoardClient, f: P.StateFrame, enable: bool = True) -> P.StateFrame:
    """One lockstep cycle by the gateway: motors on (or off), zero torque, hand released."""
    c.send_hand(f.seq, False, (0.0, 0.0), (0.0, 0.0))
    seq = c.send_command(f.seq, (0, 0), enable, False)
    for _ in range(50):
        g = c.receive(0.2)
        if g is not None and g.cmd_ack == seq:
            return g
    raise AssertionError(f"no answer to the command for state {f.seq}")


def _sync(c: BoardClient) -> P.StateFrame:
    for _ in range(20):
        c.send_command(P.NO_ACK, (0, 0), False, True)
        f = c.receive(0.1)
        if f is not None:
            return f
    raise AssertionError("no state")


def _rejected(lines: list[str]) -> dict[str, int]:
    """The emulator's final "rejected: kind n, ..." counts."""
    last = next(ln for ln in reversed(lines) if "rejected:" in ln)
    return {k: int(v) for k, v in re.findall(r"(\w+) (\d+)", last.split("rejected:", 1)[1])}


def _commands(sent: list[bytes]) -> list[bytes]:
    return [d for d in sent if d[3] == P.COMMAND]


def test_foreign_socket_cannot_move_reset_or_hijack(tmp_path: Path) -> None:
    key_file = tmp_path / "board.key"
    psk = board_key(key_file, create=True)
    with running_emulator(lockstep=True, lockstep_timeout=30.0, key_file=key_file) as emu:
        board = parse_address(emu.address)
        gw = RecordingClient(emu.address, 2, psk)
        evil = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        evil.settimeout(0.05)
        try:
            _open(gw)
            f = _sync(gw)
            for _ in range(5):
                f = _cycle(gw, f)
            assert f.status & P.ST_ENABLED and not f.status & P.ST_BRAKE
            enc0 = f.encoders
            sid = gw.session
            assert sid is not None
            wrong = bytes(32)

            def attack(data: bytes) -> None:
                evil.sendto(data, board)

            # 1. forged full-torque commands for the current state: untagged, wrong key, our session number
            forged = P.encode_command(P.CommandFrame(gw.cmd_seq + 1, f.seq, P.CMD_ENABLE, FULL), wrong, sid)
            attack(forged)
            attack(forged[:-16] + bytes(16))
            attack(P.encode_command(P.CommandFrame(0, f.seq, P.CMD_ENABLE, FULL), wrong, P.NO_SESSION))
            # 2. forged sync request (it used to restart the command sequence)
            attack(P.encode_command(P.CommandFrame(0, P.NO_ACK, P.CMD_ENABLE, FULL), wrong, sid))
            # 3. replays of what the gateway sent: commands, hand frames
            for d in gw.sent[-6:]:
                attack(d)
            f = _cycle(gw, f)
            # 4. a replayed HELLO: the board offers a session to the attacker, who cannot use it
            hello = next(d for d in gw.sent if d[3] == P.HELLO)
            attack(hello)
            welcome = evil.recv(2048)
            assert welcome[3] == P.WELCOME  # an offer tagged with the key the attacker lacks
            w = P.decode(welcome, psk)
            assert isinstance(w, P.WelcomeFrame) and w.session != sid
            attack(P.encode_command(P.CommandFrame(0, f.seq, P.CMD_ENABLE, FULL), wrong, w.session))
            for _ in range(5):
                f = _cycle(gw, f)  # the gateway's session goes on
            # 5. the gateway opens a new session; everything of the old one is dead
            old = _commands(gw.sent)
            gw.session = None
            _open(gw)
            assert gw.session != sid
            f = _cycle(gw, f)
            for d in old[-5:]:
                attack(d)
            f = _cycle(gw, f)
            # no state frame ever went to the attacker
            with pytest.raises(TimeoutError):
                while True:
                    assert evil.recv(2048)[3] != P.STATE
            assert f.encoders == enc0, "the arm moved"
            assert f.status & P.ST_ENABLED

            # 6. e-stop: a press from anyone is honoured, even untagged
            attack(P.encode_estop(P.EstopFrame(0, True), wrong))
            assert emu.wait_for("e-stop pressed", 5.0)
            f = _cycle(gw, f)
            assert f.status & P.ST_ESTOP and not f.status & P.ST_ENABLED
            # a forged release and a forged reset (command with enable clear) do nothing
            attack(P.encode_estop(P.EstopFrame(1, False), wrong))
            assert gw.session is not None
            attack(P.encode_command(P.CommandFrame(gw.cmd_seq + 3, f.seq, 0, (0, 0)), wrong, gw.session))
            f = _cycle(gw, f)
            f = _cycle(gw, f, enable=True)
            assert f.status & P.ST_ESTOP and not f.status & P.ST_ENABLED
            # the gateway's authenticated release (session key, fresh e-stop sequence) and its reset do
            assert gw.send_estop(False) is not None
            assert emu.wait_for("e-stop released", 5.0)
            f = _cycle(gw, f, enable=False)  # reset
            f = _cycle(gw, f, enable=True)
            assert not f.status & P.ST_ESTOP and f.status & P.ST_ENABLED
            assert f.encoders == enc0, "the arm moved"
        finally:
            evil.close()
            gw.close()
    counts = _rejected(emu.lines)
    assert counts.get("auth", 0) == 5, counts  # forged commands (3), sync request, forged reset
    assert counts.get("estop_release_refused", 0) == 1, counts  # the forged release
    assert counts.get("session", 0) == 6, counts  # a command of no session, the old session's 5 replays
    assert counts.get("duplicate", 0) + counts.get("out_of_order", 0) + counts.get("hand_sequence", 0) >= 6, counts
    assert counts.get("estop_unauthenticated", 0) == 1, counts
    assert sum("bound to the gateway" in ln for ln in emu.lines) == 2, emu.lines  # the gateway's two sessions only


def test_a_gateway_without_the_key_gets_no_session(tmp_path: Path) -> None:
    key_file = tmp_path / "board.key"
    board_key(key_file, create=True)
    with running_emulator(lockstep=True, key_file=key_file) as emu:
        c = BoardClient(emu.address, 2, bytes(range(32)))  # a key, but not the board's
        try:
            for _ in range(5):
                c.hello()
                assert c.receive(0.1) is None
            assert c.session is None
            c.send_command(P.NO_ACK, (0, 0), True, False)  # without a session nothing is even sent
            assert c.receive(0.2) is None
        finally:
            c.close()
    assert _rejected(emu.lines).get("auth", 0) == 5


def test_key_file_must_be_private(tmp_path: Path) -> None:
    from services.plant.board_link import BoardKeyError, load_key

    path = tmp_path / "k"
    assert board_key(path, create=True) == load_key(path)
    path.chmod(0o644)
    with pytest.raises(BoardKeyError, match="readable by others"):
        load_key(path)
    path.chmod(0o600)
    path.write_text("abc\n")
    with pytest.raises(BoardKeyError, match="64 hex digits"):
        load_key(path)


# ---------------------------------------------------------------------- issue 24, finding 5: a fresh e-stop release
PUSH = (2000, -1000)  # DAC counts: 4 N*m and -1 N*m, what a controller asks once the arm is enabled again
MAX_MOTION = 1e-3  # [m] of the tool point while the e-stop must hold


def _lines_with(emu: EmulatorProcess, text: str) -> int:
    return sum(text in ln for ln in emu.lines)


def _wait_lines(emu: EmulatorProcess, text: str, n: int, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while _lines_with(emu, text) < n:
        assert time.monotonic() < deadline, f"no {n}th line with {text!r}: {emu.lines[-10:]}"
        time.sleep(0.01)


def _refused_total(emu: EmulatorProcess) -> int:
    """The emulator's running count of refused e-stop releases, from its newest refusal line."""
    totals = [int(m.group(1)) for ln in emu.lines if (m := re.search(r"estop_release_refused (\d+)", ln))]
    return max(totals, default=0)


def _release(gw: BoardClient) -> None:
    """The operator's authenticated e-stop release, sent by the gateway."""
    gw.send_estop(False)


def _ee(gw: BoardClient, f: P.StateFrame) -> tuple[float, float]:
    """The FMU's tool point [m] in state ``f`` (the emulator's truth frame that went with it)."""
    assert gw.truth is not None and gw.truth.seq == f.seq
    return gw.truth.ee


def _push(gw: BoardClient, f: P.StateFrame, n: int) -> P.StateFrame:
    """As a gateway would: enable clear (which resets a released e-stop), then n cycles motors on, torque PUSH."""
    f = _cycle(gw, f, enable=False)
    for _ in range(n):
        gw.send_hand(f.seq, False, (0.0, 0.0), (0.0, 0.0))
        seq = gw.send_command(f.seq, PUSH, True, False)
        for _ in range(50):
            g = gw.receive(0.2)
            if g is not None and g.cmd_ack == seq:
                f = g
                break
        else:
            raise AssertionError(f"no answer to the command for state {f.seq}")
    return f


def _assert_held(gw: BoardClient, f: P.StateFrame, ee0: tuple[float, float], what: str) -> None:
    moved = math.dist(_ee(gw, f), ee0)
    assert f.status & P.ST_ESTOP and not f.status & P.ST_ENABLED, (
        f"{what}: the e-stop was released and reset (status 0x{f.status:02x}); the tool moved {moved * 1e3:.1f} mm"
    )
    assert moved < MAX_MOTION, f"{what}: the tool moved {moved * 1e3:.3f} mm under a latched e-stop"


def test_a_replayed_estop_release_is_refused(tmp_path: Path) -> None:
    """Captured off the wire, an authenticated release replays neither in its session nor after a re-handshake."""
    key_file = tmp_path / "board.key"
    psk = board_key(key_file, create=True)
    with running_emulator(lockstep=True, lockstep_timeout=30.0, key_file=key_file) as emu:
        board = parse_address(emu.address)
        gw = RecordingClient(emu.address, 2, psk)
        evil = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            _open(gw)
            f = _sync(gw)
            for _ in range(5):
                f = _cycle(gw, f)
            # the e-stop is pressed (by anyone: an untagged press), the operator releases it, the gateway resets
            evil.sendto(P.encode_estop(P.EstopFrame(0, True), bytes(32)), board)
            _wait_lines(emu, "e-stop pressed", 1)
            f = _cycle(gw, f, enable=False)
            assert f.status & P.ST_ESTOP
            _release(gw)
            _wait_lines(emu, "e-stop released", 1)
            f = _cycle(gw, f, enable=False)
            f = _cycle(gw, f, enable=True)
            assert not f.status & P.ST_ESTOP and f.status & P.ST_ENABLED
            captured = [d for d in gw.sent if d[3] == P.ESTOP][-1]  # what an eavesdropper recorded

            # 1. pressed again (the wired button); the attacker replays the recorded release
            emu.estop(True)
            _wait_lines(emu, "e-stop pressed", 2)
            f = _cycle(gw, f, enable=False)
            ee0, before = _ee(gw, f), _refused_total(emu)
            evil.sendto(captured, board)
            f = _push(gw, f, 100)  # the gateway's enable-clear, then full work
            _assert_held(gw, f, ee0, "a replayed release in its own session")
            _wait_lines(emu, "e-stop release refused", 1)
            assert _refused_total(emu) == before + 1
            assert _lines_with(emu, "e-stop released") == 1

            # 2. the gateway opens a new session: the old session's release is refused as well
            gw.session = None
            _open(gw)
            f = _cycle(gw, f, enable=False)
            ee0 = _ee(gw, f)
            evil.sendto(captured, board)
            f = _push(gw, f, 100)
            _assert_held(gw, f, ee0, "a release of the previous session")
            _wait_lines(emu, "e-stop release refused", 2)
            assert _refused_total(emu) == before + 2

            # a fresh release of the gateway still works (fail safe, not fail dead)
            _release(gw)
            _wait_lines(emu, "e-stop released", 2)
            f = _cycle(gw, f, enable=False)
            f = _cycle(gw, f, enable=True)
            assert not f.status & P.ST_ESTOP and f.status & P.ST_ENABLED
        finally:
            evil.close()
            gw.close()
    counts = _rejected(emu.lines)
    assert counts.get("estop_release_refused", 0) == 2, counts


def test_an_estop_release_of_an_earlier_board_run_is_refused(tmp_path: Path) -> None:
    """A release recorded before the board (emulator) restarted does not release the new run's e-stop."""
    key_file = tmp_path / "board.key"
    psk = board_key(key_file, create=True)
    with running_emulator(lockstep=True, lockstep_timeout=30.0, key_file=key_file) as emu:
        gw = RecordingClient(emu.address, 2, psk)
        try:
            _open(gw)
            f = _sync(gw)
            emu.estop(True)
            _wait_lines(emu, "e-stop pressed", 1)
            f = _cycle(gw, f, enable=False)
            _release(gw)
            _wait_lines(emu, "e-stop released", 1)
            captured = [d for d in gw.sent if d[3] == P.ESTOP][-1]
        finally:
            gw.close()
    with running_emulator(lockstep=True, lockstep_timeout=30.0, key_file=key_file) as emu:
        board = parse_address(emu.address)
        gw = RecordingClient(emu.address, 2, psk)
        evil = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            _open(gw)
            f = _sync(gw)
            f = _cycle(gw, f)
            emu.estop(True)
            _wait_lines(emu, "e-stop pressed", 1)
            f = _cycle(gw, f, enable=False)
            ee0 = _ee(gw, f)
            evil.sendto(captured, board)
            f = _push(gw, f, 100)
            _assert_held(gw, f, ee0, "a release of the board's previous run")
            _wait_lines(emu, "e-stop release refused", 1)
            assert _refused_total(emu) == 1
        finally:
            evil.close()
            gw.close()
    assert _rejected(emu.lines).get("estop_release_refused", 0) == 1
