"""PC side of the board link: the board's key, the gateway's frame receiver (pure) and its UDP socket.

:func:`load_key` reads a board's pre-shared key file (:func:`create_key` makes one).

:class:`StateReceiver` is the gateway's decoder: bytes in, an accepted :class:`StateFrame` or
None out, with every rejection counted by reason (wrong session, bad tag, wrong version, wrong
length or shape, wrong magic or type, bad values, duplicate, out-of-order) and sequence gaps
counted as lost frames. It never raises, whatever the bytes.

:class:`BoardClient` owns a UDP socket connected to the board (so datagrams from anyone else
are dropped by the kernel), opens a session (HELLO -> WELCOME, docs/board-protocol.md) and
sends command frames, e-stop frames and, to the emulator, hand frames, tagged with the session
key. An e-stop release acts on the board only as a fresh frame of the bound session (its e-stop
sequence newer than every one the board took), so a recorded release never releases again.
"""

from __future__ import annotations

import os
import socket
import stat
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

from contracts import board as P  # noqa: N812

RejectHook = Callable[[str, str], None]
MAX_DATAGRAMS_PER_CALL = 4096  # bounds one receive() under a flood of invalid datagrams


def parse_address(text: str) -> tuple[str, int]:
    """``"127.0.0.1:47210"`` -> ``("127.0.0.1", 47210)``; raises ValueError on anything else."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"board address {text!r} is not HOST:PORT")
    return host.strip("[]"), int(port)


class BoardKeyError(ValueError):
    """A board key file that cannot be used (missing, malformed, readable by others)."""


def load_key(path: Path) -> bytes:
    """The 32-byte pre-shared key in ``path`` (64 hex digits), which only its owner may read."""
    try:
        st = path.stat()
        text = path.read_text().strip()
    except OSError as exc:
        raise BoardKeyError(f"board key file {path}: {exc.strerror or exc}") from exc
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise BoardKeyError(f"board key file {path}: readable by others (mode {st.st_mode & 0o777:o}); chmod 600 it")
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != P.KEY_BYTES:
        raise BoardKeyError(f"board key file {path}: expected {2 * P.KEY_BYTES} hex digits")
    return key


def create_key(path: Path) -> bool:
    """Write a fresh random key to ``path`` (mode 0600) unless it exists; True if written now.

    Atomic (a complete temporary file hard-linked into place), so a board emulator and a
    gateway that start together agree on one key."""
    if path.exists():
        return False
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(os.urandom(P.KEY_BYTES).hex() + "\n")
    try:
        os.link(tmp, path)
        return True
    except FileExistsError:
        return False
    finally:
        tmp.unlink()


def board_key(path: Path, create: bool) -> bytes:
    """The board's key from ``path``, made first if missing and ``create`` (an emulator)."""
    if create:
        create_key(path)
    return load_key(path)


class StateReceiver:
    """Decodes state frames of a board with ``dof`` joints and ``n_force`` force axes, tagged
    with the key of session ``session`` (None: no session open yet, every frame is refused).

    ``on_reject(reason, detail)`` is called for every rejected datagram (reason: one of
    :data:`protocol.REASONS`, ``"shape"``, ``"duplicate"`` or ``"out_of_order"``).
    """

    def __init__(self, dof: int, n_force: int = 2, on_reject: RejectHook | None = None) -> None:
        self.dof = dof
        self.n_force = n_force
        self.filter = P.SequenceFilter()
        self.rejected: Counter[str] = Counter()
        self.on_reject = on_reject
        self.session: int | None = None
        self.key: bytes | None = None

    def open(self, session: int, key: bytes) -> None:
        """Accept frames of session ``session`` (tagged with ``key``) from now on; the board's
        sequence starts afresh for the filter."""
        self.session, self.key = session, key
        self.filter.reset()

    def key_for(self, session: int) -> bytes | None:
        """The key of ``session`` if it is the open one."""
        return self.key if session == self.session else None

    @property
    def lost(self) -> int:
        """State frames never received (sequence gaps between accepted frames)."""
        return self.filter.lost

    @property
    def accepted(self) -> int:
        """State frames accepted."""
        return self.filter.accepted

    def _reject(self, reason: str, detail: str) -> None:
        self.rejected[reason] += 1
        if self.on_reject is not None:
            self.on_reject(reason, detail)

    def feed(self, data: bytes | bytearray | memoryview) -> P.StateFrame | None:
        """The frame if ``data`` is a valid, new state frame of this board, else None (counted)."""
        try:
            f = P.decode_state(data, self.key_for(P.header(data)[1]))
        except P.FrameError as exc:
            self._reject(exc.reason, str(exc))
            return None
        if len(f.encoders) != self.dof or len(f.forces) != self.n_force:
            self._reject("shape", f"{len(f.encoders)} joints / {len(f.forces)} force axes, expected {self.dof} / 2")
            return None
        verdict = self.filter.accept(f.seq)
        if verdict != "ok":
            self._reject(verdict, f"state seq {f.seq} after {self.filter.last}")
            return None
        return f


class BoardClient:
    """A UDP socket connected to the board at ``address`` (``HOST:PORT``), with a receiver;
    ``psk``: the board's pre-shared key. Call :meth:`hello` (and :meth:`receive`) until
    :attr:`session` is set before commands can act."""

    def __init__(
        self, address: str, dof: int, psk: bytes, n_force: int = 2, on_reject: RejectHook | None = None
    ) -> None:
        if len(psk) != P.KEY_BYTES:
            raise ValueError(f"board key: {P.KEY_BYTES} bytes")
        self.address = parse_address(address)
        self.dof = dof
        self.psk = psk
        self.session: int | None = None
        self.key = b""  # the open session's key
        self.sessions = 0  # sessions opened
        self._nonce: bytes | None = None  # of the HELLO awaiting its WELCOME
        self.receiver = StateReceiver(dof, n_force, on_reject)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 18)
        self.sock.connect(self.address)
        self._buf = bytearray(2048)
        self._view = memoryview(self._buf)
        self.cmd_seq = 0
        self.hand_seq = 0
        self.estop_seq = 0
        self.truth: P.TruthFrame | None = None  # newest simulation truth frame (emulator only)
        self.send_errors = 0

    # ---------------------------------------------------------------- send
    def _send(self, data: bytes) -> None:
        try:
            self.sock.send(data)
        except OSError:  # e.g. ECONNREFUSED from an earlier ICMP: the board is not there (yet)
            self.send_errors += 1

    def hello(self) -> None:
        """Ask the board for a new session (a fresh nonce; an older pending HELLO is forgotten)."""
        self._nonce = P.new_nonce()
        self._send(P.encode_hello(P.HelloFrame(self._nonce), self.psk))

    @property
    def rekey_due(self) -> bool:
        """The session has used half its sequence space: open the next one (docs/board-protocol.md)."""
        return max(self.cmd_seq, self.hand_seq, self.estop_seq) >= P.SESSION_FRAMES // 2 and self._nonce is None

    def _welcome(self, view: memoryview) -> None:
        try:
            w = P.decode(view, self.psk)
        except P.FrameError as exc:
            self.receiver._reject(exc.reason, f"welcome frame: {exc}")
            return
        if not isinstance(w, P.WelcomeFrame) or self._nonce is None or w.gw_nonce != self._nonce:
            self.receiver._reject("session", "a welcome frame answering no hello of ours (a replay?)")
            return
        self._nonce = None
        self.session = w.session
        self.key = P.session_key(self.psk, w.session, w.gw_nonce, w.board_nonce)
        self.receiver.open(w.session, self.key)
        self.cmd_seq = self.hand_seq = self.estop_seq = 0
        self.truth = None
        self.sessions += 1

    def send_command(self, ack: int, dac: tuple[int, ...], enable: bool, brake: bool) -> int:
        """Send a command frame answering state ``ack`` (NO_ACK: sync request); return its sequence.

        Without a session nothing is sent (the board would refuse it)."""
        seq = self.cmd_seq
        if self.session is None:
            return seq
        if self.rekey_due:
            self.hello()
        self.cmd_seq = (seq + 1) % P.SEQ_MOD
        flags = (P.CMD_ENABLE if enable else 0) | (P.CMD_BRAKE if brake else 0)
        self._send(P.encode_command(P.CommandFrame(seq, ack, flags, dac), self.key, self.session))
        return seq

    def send_estop(self, pressed: bool) -> int | None:
        """Press (True) or release (False) the board's e-stop; return the frame's e-stop sequence.

        Tagged with the session key and numbered in the session, so the board takes a release once
        and never again. A release needs a session the board has bound (after the first command
        of the session); without a session a release is not sent (None), a press goes without a
        valid tag (None; the board honours a press from anyone)."""
        if self.session is None:
            if pressed:
                self._send(P.encode_estop(P.EstopFrame(0, True), bytes(P.KEY_BYTES), P.NO_SESSION))
            return None
        if self.rekey_due:
            self.hello()
        seq = self.estop_seq
        self.estop_seq = (seq + 1) % P.SEQ_MOD
        self._send(P.encode_estop(P.EstopFrame(seq, pressed), self.key, self.session))
        return seq

    def send_hand(
        self, for_state: int, engaged: bool, anchor: tuple[float, float], velocity: tuple[float, float]
    ) -> None:
        """Send the simulated hand (emulator only) for the step after state ``for_state``."""
        if self.session is None:
            return
        seq = self.hand_seq
        self.hand_seq = (seq + 1) % P.SEQ_MOD
        frame = P.HandFrame(seq, for_state % P.SEQ_MOD, engaged, anchor, velocity)
        self._send(P.encode_hand(frame, self.key, self.session))

    # ---------------------------------------------------------------- receive
    def receive(self, timeout: float) -> P.StateFrame | None:
        """The next accepted state frame within ``timeout`` [s] of wall time, else None."""
        deadline = time.monotonic() + timeout
        for _ in range(MAX_DATAGRAMS_PER_CALL):
            remaining = deadline - time.monotonic()
            try:
                if remaining <= 0:
                    self.sock.setblocking(False)
                else:
                    self.sock.settimeout(remaining)
                n = self.sock.recv_into(self._buf)
            except (TimeoutError, BlockingIOError):
                return None
            except OSError:  # ICMP port unreachable: nobody listens at the board address yet
                if remaining <= 0:
                    return None
                time.sleep(min(0.001, max(remaining, 0.0)))
                continue
            view = self._view[:n]
            if n > 3 and view[3] == P.TRUTH:
                self._take_truth(view)
                continue
            if n > 3 and view[3] == P.WELCOME:
                self._welcome(view)
                continue
            f = self.receiver.feed(view)
            if f is not None:
                return f
            if remaining <= 0:
                continue  # drain what is buffered
        return None

    def _take_truth(self, view: memoryview) -> None:
        try:
            t = P.decode(view, self.receiver.key_for(P.header(view)[1]))
        except P.FrameError as exc:
            self.receiver._reject(exc.reason, f"truth frame: {exc}")
            return
        if isinstance(t, P.TruthFrame):
            self.truth = t

    def drain(self) -> P.StateFrame | None:
        """The newest accepted state frame already buffered (non-blocking), else None."""
        newest = None
        for _ in range(MAX_DATAGRAMS_PER_CALL):
            f = self.receive(0.0)
            if f is None:
                break
            newest = f
        return newest

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()
