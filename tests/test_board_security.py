"""Attacks on the board link (issue 13) from a foreign UDP socket, against the real emulator process.

An authenticated gateway (it holds the board's key) keeps the arm enabled with zero torque in
lockstep; between its cycles a second socket on the same machine, which has no key but sees
every datagram the gateway sent (as anyone on the cell's network would), tries: commands with
full torque (untagged, wrongly tagged, in the gateway's own session number), replays of the
gateway's commands, hand frames and sync requests, a replayed HELLO, old-session frames after
the gateway opened a new session, a forged e-stop release and reset. Nothing moves the arm (its
encoders do not change by one count), the attacker gets no state frame, each refusal is counted
by the emulator, and an e-stop press from the attacker is honoured (stopping is always allowed).
"""

from __future__ import annotations

import re
import socket
from pathlib import Path

import pytest

from contracts import board as P  # noqa: N812
from leadthrough.board_emulator.emulator import running_emulator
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
            # the authenticated release (the key's tag) and the gateway's reset do
            gw.sock.send(P.encode_estop(P.EstopFrame(2, False), psk))
            assert emu.wait_for("e-stop released", 5.0)
            f = _cycle(gw, f, enable=False)  # reset
            f = _cycle(gw, f, enable=True)
            assert not f.status & P.ST_ESTOP and f.status & P.ST_ENABLED
            assert f.encoders == enc0, "the arm moved"
        finally:
            evil.close()
            gw.close()
    counts = _rejected(emu.lines)
    assert counts.get("auth", 0) == 6, counts  # forged commands (3), sync request, forged release and reset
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
