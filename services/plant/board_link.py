"""PC side of the board link: the gateway's frame receiver (pure) and its UDP socket.

:class:`StateReceiver` is the gateway's decoder: bytes in, an accepted :class:`StateFrame` or
None out, with every rejection counted by reason (bad CRC, wrong version, wrong length or
shape, wrong magic or type, bad values, duplicate, out-of-order) and sequence gaps counted as
lost frames. It never raises, whatever the bytes.

:class:`BoardClient` owns a UDP socket connected to the board (so datagrams from anyone else
are dropped by the kernel) and sends command frames and, to the emulator, hand frames.
"""

from __future__ import annotations

import socket
import time
from collections import Counter
from collections.abc import Callable

from contracts import board as P  # noqa: N812

RejectHook = Callable[[str, str], None]
MAX_DATAGRAMS_PER_CALL = 4096  # bounds one receive() under a flood of invalid datagrams


def parse_address(text: str) -> tuple[str, int]:
    """``"127.0.0.1:47210"`` -> ``("127.0.0.1", 47210)``; raises ValueError on anything else."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"board address {text!r} is not HOST:PORT")
    return host.strip("[]"), int(port)


class StateReceiver:
    """Decodes state frames of a board with ``dof`` joints and ``n_force`` force axes.

    ``on_reject(reason, detail)`` is called for every rejected datagram (reason: one of
    :data:`protocol.REASONS`, ``"shape"``, ``"duplicate"`` or ``"out_of_order"``).
    """

    def __init__(self, dof: int, n_force: int = 2, on_reject: RejectHook | None = None) -> None:
        self.dof = dof
        self.n_force = n_force
        self.filter = P.SequenceFilter()
        self.rejected: Counter[str] = Counter()
        self.on_reject = on_reject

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
            f = P.decode_state(data)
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
    """A UDP socket connected to the board at ``address`` (``HOST:PORT``), with a receiver."""

    def __init__(self, address: str, dof: int, n_force: int = 2, on_reject: RejectHook | None = None) -> None:
        self.address = parse_address(address)
        self.dof = dof
        self.receiver = StateReceiver(dof, n_force, on_reject)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 18)
        self.sock.connect(self.address)
        self._buf = bytearray(2048)
        self._view = memoryview(self._buf)
        self.cmd_seq = 0
        self.hand_seq = 0
        self.truth: P.TruthFrame | None = None  # newest simulation truth frame (emulator only)
        self.send_errors = 0

    # ---------------------------------------------------------------- send
    def _send(self, data: bytes) -> None:
        try:
            self.sock.send(data)
        except OSError:  # e.g. ECONNREFUSED from an earlier ICMP: the board is not there (yet)
            self.send_errors += 1

    def send_command(self, ack: int, dac: tuple[int, ...], enable: bool, brake: bool) -> int:
        """Send a command frame answering state ``ack`` (NO_ACK: sync request); return its sequence."""
        seq = self.cmd_seq
        self.cmd_seq = (seq + 1) % P.SEQ_MOD
        flags = (P.CMD_ENABLE if enable else 0) | (P.CMD_BRAKE if brake else 0)
        self._send(P.encode_command(P.CommandFrame(seq, ack, flags, dac)))
        return seq

    def send_hand(
        self, for_state: int, engaged: bool, anchor: tuple[float, float], velocity: tuple[float, float]
    ) -> None:
        """Send the simulated hand (emulator only) for the step after state ``for_state``."""
        seq = self.hand_seq
        self.hand_seq = (seq + 1) % P.SEQ_MOD
        self._send(P.encode_hand(P.HandFrame(seq, for_state % P.SEQ_MOD, engaged, anchor, velocity)))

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
            f = self.receiver.feed(view)
            if f is not None:
                return f
            if remaining <= 0:
                continue  # drain what is buffered
        return None

    def _take_truth(self, view: memoryview) -> None:
        try:
            t = P.decode(view)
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
