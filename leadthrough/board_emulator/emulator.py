"""The board emulator: the firmware side of docs/board-protocol.md, backed by the ScaraPlant FMU.

``leadthrough board-emulator --listen 127.0.0.1:PORT [--lockstep | --realtime]``

* **Sessions** (protocol version 3): a HELLO tagged with the board's pre-shared key gets a
  WELCOME with a fresh session; the board binds to it (and to the sender's address) at the first
  frame tagged with that session's key. Until then the current session goes on, so a replayed
  HELLO opens nothing an attacker can use. State frames go only to the bound gateway.
* **realtime**: one board cycle every 1 ms of wall time: apply the newest valid command, step
  the FMU by 1 ms, send a state frame to the gateway (the source of the newest valid command).
* **lockstep**: one board cycle per command that answers the current state (``ack == seq``);
  a command answering the previous state (a retransmission) gets the current state again; a
  sync request (``ack == NO_ACK``) gets the current state without a step. If commands stop
  for ``--lockstep-timeout`` of wall time after the first one, the board runs on its own
  1 kHz clock (as in realtime) until a command answers its current state again, so its
  watchdog also works in lockstep.
* **Watchdog** (board time): once armed by the first valid command, every cycle that starts
  10 ms or more after the newest valid command arrived runs with the motors disabled and the
  brake on, and the state frames carry ST_WATCHDOG; fresh commands clear it.
* **E-stop**: an ESTOP frame on the board's port, or SIGUSR1 (press) and SIGUSR2 (release, the
  wired button). A press is honoured from anyone, even untagged or replayed. A release needs a
  fresh frame: tagged with the bound session's key, with an e-stop sequence newer than every
  e-stop frame accepted in that session (the sequence restarts only when a new session binds).
  Any other release (another or an earlier session or board run, a bad tag, a replay) is
  refused, leaves the e-stop as it was, is counted as ``estop_release_refused`` and logged
  with its running total. While pressed, and after release until an authenticated command with
  the enable bit clear arrives, the motors are off, the brake on and ST_ESTOP set.
* **Hand** (simulation only): HAND frames carry the simulated operator's hand for the FMU; a
  hand older than 10 ms of board time lets go.

Bad datagrams (wrong session, bad tag, replayed, malformed) are counted by reason, never act
and never stop the board.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from contracts import board as P  # noqa: N812
from leadthrough.sandbox import terminate, wait_for_line
from plant_fmu.plant import PlantInputs, PlantOutputs, ScaraFMU
from services.common.robot import START_POSE, RobotConfig
from services.plant.calibration import Calibration

DT_US = 1000  # board cycle [us] (1 kHz)
WATCHDOG_US = 10_000  # no valid command for this long [us of board time] -> motors off, brake on
HAND_STALE_US = 10_000  # a hand frame older than this [us of board time] lets go
READY = re.compile(r"listening on (\S+):(\d+)")


PENDING_SESSIONS = 4  # sessions offered (WELCOME sent) but not yet bound, newest kept
REFUSED_LOG_ALL = 16  # refused e-stop releases logged one by one; beyond, only at powers of two
_REFUSAL_WHY = {
    "session": "not of the bound session: recorded in an earlier session or board run",
    "auth": "bad tag",
    "duplicate": "replayed: its e-stop sequence was taken already",
    "out_of_order": "replayed: older than the newest e-stop frame of the session",
    "session_expired": "the session's sequence space is used up",
}


@dataclass(slots=True)
class _Session:
    sid: int
    key: bytes
    welcome: bytes  # the WELCOME frame that offered it (sent again to a repeated HELLO)


@dataclass(slots=True)
class _Command:
    seq: int
    flags: int
    torque: tuple[float, float]
    rx_us: int  # board time when it arrived [us]


class BoardEmulator:
    """One emulated board: the FMU, its calibration, the watchdog, e-stop and the UDP socket.

    ``robot``: the robot YAML (FMU parameters and ``board:`` calibration); ``listen``: UDP
    (host, port) to bind (port 0: any); ``lockstep``: step per command; ``seed`` and ``q0``
    [rad]: FMU noise seed and start pose; ``lockstep_timeout`` [s of wall time].
    """

    def __init__(
        self,
        robot: RobotConfig,
        listen: tuple[str, int],
        *,
        psk: bytes,
        lockstep: bool,
        seed: int = 0,
        q0: tuple[float, float] = START_POSE,
        lockstep_timeout: float = 2.5,
        quiet: bool = False,
    ) -> None:
        from plant_fmu.build import build_fmu

        if robot.dof != 2:
            raise ValueError(f"the emulator runs the 2-joint ScaraPlant FMU; robot {robot.name!r} has {robot.dof}")
        self.cal = Calibration.from_robot(robot)
        if len(psk) != P.KEY_BYTES:
            raise ValueError(f"board key: {P.KEY_BYTES} bytes")
        self.psk = psk
        self.session: _Session | None = None  # the bound session
        self.pending: dict[bytes, _Session] = {}  # gateway nonce -> offered session (insertion order)
        self.sessions = 0
        self.lockstep = lockstep
        self.lockstep_timeout = lockstep_timeout
        self.quiet = quiet
        self.dt = DT_US * 1e-6
        self.fmu = ScaraFMU(robot, seed=seed, q0=q0, fmu_path=build_fmu())
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)  # bursts of junk must not drop commands
        try:
            self.sock.bind(listen)
        except OSError:
            self.fmu.close()
            self.sock.close()
            raise
        self.address: tuple[str, int] = self.sock.getsockname()
        self._buf = bytearray(2048)
        self._view = memoryview(self._buf)
        # board state
        self.seq = 0
        self.t_us = 0
        self.out: PlantOutputs = self.fmu.outputs()
        self.status = P.ST_BRAKE
        self.peer: tuple[str, int] | None = None
        self.sim_addr: tuple[str, int] | None = None  # who sends HAND frames (and so gets TRUTH frames)
        self.cmd_filter = P.SequenceFilter()
        self.cmd: _Command | None = None  # newest valid command
        self.cmd_ack = P.NO_ACK
        self.hand: P.HandFrame | None = None
        self.hand_rx_us = 0
        self.hand_filter = P.SequenceFilter()
        self.estop_filter = P.SequenceFilter()  # e-stop frames of the bound session
        self.estop_pressed = False
        self.estop_latched = False
        self.watchdog = False
        self.fault = False
        self.rejected: Counter[str] = Counter()
        self.ticks = 0
        self.overruns = 0
        self.free_running = not lockstep
        self._last_cmd_wall: float | None = None  # wall time of the newest stepping command
        self._engaged = False  # the hand gripped during the last cycle
        self.pending_estop: bool | None = None  # set by SIGUSR1/SIGUSR2, applied by the main loop
        self._frame = self._state_frame()

    # ---------------------------------------------------------------- helpers
    def log(self, text: str) -> None:
        """One line on stderr."""
        if not self.quiet:
            print(f"[board-emulator] {text}", file=sys.stderr, flush=True)

    def _state_frame(self) -> bytes:
        if self.session is None:
            return b""
        o = self.out
        status = self.status | (P.ST_END_STOP if (o.end_stop[0] or o.end_stop[1]) else 0)
        if self._engaged:
            status |= P.ST_ENABLING
        return P.encode_state(
            P.StateFrame(
                seq=self.seq,
                time_us=self.t_us,
                cmd_ack=self.cmd_ack,
                status=status,
                encoders=self.cal.counts_from_q(o.q),
                forces=self.cal.adc_from_force(o.force_sensor),
            ),
            self.session.key,
            self.session.sid,
        )

    def _send_state(self) -> None:
        sess = self.session
        if self.peer is not None and sess is not None and self._frame:
            try:
                if self.sim_addr == self.peer:  # simulation only: the FMU's truth for this state, just before it
                    o = self.out
                    truth = P.TruthFrame(self.seq, o.ee, o.contact_force, o.qd)
                    self.sock.sendto(P.encode_truth(truth, sess.key, sess.sid), self.peer)
                self.sock.sendto(self._frame, self.peer)
            except OSError:
                self.rejected["send_error"] += 1

    # ---------------------------------------------------------------- one board cycle
    def tick(self) -> None:
        """One board cycle: decide the actuation (watchdog, e-stop, fault), step the FMU, send the state."""
        c = self.cmd
        if c is not None and self.t_us - c.rx_us >= WATCHDOG_US:
            if not self.watchdog:
                self.log(
                    f"watchdog: no valid command since board time {c.rx_us * 1e-6:.6f} s; "
                    f"motors disabled, brake on at board time {self.t_us * 1e-6:.6f} s"
                )
            self.watchdog = True
        enable, brake = False, True  # no command yet, watchdog, e-stop or fault: motors off, brake on
        torque = (0.0, 0.0)
        if c is not None and not (self.watchdog or self.estop_latched or self.fault):
            enable, brake, torque = bool(c.flags & P.CMD_ENABLE), bool(c.flags & P.CMD_BRAKE), c.torque
        h = self.hand
        engaged = h is not None and h.engaged and self.t_us - self.hand_rx_us < HAND_STALE_US
        inp = PlantInputs(
            torque=torque if enable else (0.0, 0.0),
            enable=enable,
            brake=brake,
            hand_anchor=h.anchor if (h is not None and engaged) else (0.0, 0.0),
            hand_velocity=h.velocity if (h is not None and engaged) else (0.0, 0.0),
            hand_engaged=engaged,
        )
        self._engaged = engaged
        if not self.fault:
            try:
                self.out = self.fmu.step(self.dt, inp)
            except Exception as exc:
                self.fault = True
                self.log(f"fault: the FMU failed ({exc}); motors disabled, brake on")
        self.seq = (self.seq + 1) % P.SEQ_MOD
        self.t_us += DT_US
        self.ticks += 1
        self.status = (
            (P.ST_ENABLED if enable and not self.fault else 0)
            | (P.ST_BRAKE if brake or self.out.brake_engaged or self.fault else 0)
            | (P.ST_ESTOP if self.estop_latched else 0)
            | (P.ST_WATCHDOG if self.watchdog else 0)
            | (P.ST_FAULT if self.fault else 0)
        )
        self._frame = self._state_frame()
        self._send_state()

    # ---------------------------------------------------------------- inputs
    def handle(self, data: bytes | bytearray | memoryview, addr: tuple[str, int]) -> None:
        """Process one datagram from ``addr`` (lockstep: may run a board cycle)."""
        try:
            ftype, sid = P.header(data)
            if ftype in P.PSK_TYPES:
                key: bytes | None = self.psk
            elif self.session is not None and sid == self.session.sid:
                key = self.session.key
            elif ftype == P.ESTOP:
                key = None  # e-stop frames only of the bound session (an offer binds at a command or hand frame)
            else:
                key = next((p.key for p in self.pending.values() if p.sid == sid), None)
            f = P.decode(data, key)
        except P.FrameError as exc:
            if P.estop_press(data):  # stopping is always allowed, whoever asks
                self.rejected["estop_unauthenticated"] += 1
                self.set_estop(True)
                return
            if P.estop_release(data):
                self._refuse_release(exc.reason)
                return
            self.rejected[exc.reason] += 1
            return
        if isinstance(f, P.HelloFrame):
            self._hello(f, addr)
            return
        if isinstance(f, P.EstopFrame):
            self._estop(f)
            return
        if not isinstance(f, P.CommandFrame | P.HandFrame):
            self.rejected["type"] += 1  # a state, welcome or truth frame sent to the board
            return
        if self.session is None or sid != self.session.sid:
            self._bind(sid, addr)
        if isinstance(f, P.CommandFrame):
            self._command(f, addr)
            return
        if f.seq >= P.SESSION_FRAMES:
            self.rejected["session_expired"] += 1
            return
        if self.hand_filter.accept(f.seq) == "ok":
            self.sim_addr = addr
            self.hand, self.hand_rx_us = f, self.t_us
        else:
            self.rejected["hand_sequence"] += 1

    def _hello(self, f: P.HelloFrame, addr: tuple[str, int]) -> None:
        """Offer a session to a HELLO (the same one again to a repeated HELLO); bind nothing yet."""
        offer = self.pending.get(f.nonce)
        if offer is None:
            sid = P.new_session_id()
            board_nonce = P.new_nonce()
            key = P.session_key(self.psk, sid, f.nonce, board_nonce)
            offer = _Session(sid, key, P.encode_welcome(P.WelcomeFrame(sid, f.nonce, board_nonce), self.psk))
            self.pending[f.nonce] = offer
            while len(self.pending) > PENDING_SESSIONS:
                self.pending.pop(next(iter(self.pending)))
        try:
            self.sock.sendto(offer.welcome, addr)
        except OSError:
            self.rejected["send_error"] += 1

    def _bind(self, sid: int, addr: tuple[str, int]) -> None:
        """A frame tagged with an offered session's key: that session is the gateway's now."""
        nonce = next(n for n, p in self.pending.items() if p.sid == sid)
        self.session = self.pending.pop(nonce)
        self.sessions += 1
        self.cmd_filter = P.SequenceFilter()
        self.hand_filter = P.SequenceFilter()
        self.estop_filter = P.SequenceFilter()
        self.hand = None
        self.log(f"session {self.sessions} (0x{sid:08x}) bound to the gateway at {addr[0]}:{addr[1]}")
        self._frame = self._state_frame()

    def _estop(self, f: P.EstopFrame) -> None:
        """An authenticated e-stop frame of the bound session: a press acts always, a release only if fresh."""
        verdict = "session_expired" if f.seq >= P.SESSION_FRAMES else self.estop_filter.accept(f.seq)
        if f.pressed:
            self.set_estop(True)  # a replayed press only stops, as any press may
        elif verdict == "ok":
            self.set_estop(False)
        else:
            self._refuse_release(verdict)

    def _refuse_release(self, reason: str) -> None:
        """Count and log a release that may not act (the e-stop stays as it was)."""
        self.rejected["estop_release_refused"] += 1
        n = self.rejected["estop_release_refused"]
        if n <= REFUSED_LOG_ALL or n & (n - 1) == 0:
            held = "pressed" if self.estop_pressed else "latched" if self.estop_latched else "not pressed"
            self.log(
                f"e-stop release refused ({_REFUSAL_WHY.get(reason, reason)}) at board time {self.t_us * 1e-6:.6f} s: "
                f"the e-stop stays {held}; estop_release_refused {n}"
            )

    def set_estop(self, pressed: bool) -> None:
        """Press or release the e-stop button (takes effect at the next cycle)."""
        if pressed and not self.estop_pressed:
            self.log(f"e-stop pressed at board time {self.t_us * 1e-6:.6f} s: motors disabled, brake on")
            self.estop_latched = True
        elif not pressed and self.estop_pressed:
            self.log("e-stop released: send a command with enable clear to reset")
        self.estop_pressed = pressed
        if pressed:
            self.status = (self.status & ~P.ST_ENABLED) | P.ST_BRAKE | P.ST_ESTOP
            self._frame = self._state_frame()

    def _command(self, f: P.CommandFrame, addr: tuple[str, int]) -> None:
        if len(f.dac) != 2:
            self.rejected["shape"] += 1
            return
        if f.seq >= P.SESSION_FRAMES:  # the session is used up: the gateway must open a new one
            self.rejected["session_expired"] += 1
            return
        verdict = self.cmd_filter.accept(f.seq)
        if verdict != "ok":
            self.rejected[verdict] += 1
            return
        if addr != self.peer:
            self.log(f"gateway at {addr[0]}:{addr[1]}")
        self.peer = addr
        if f.ack == P.NO_ACK:  # sync request: take its bits, answer with the current state, no step
            self._apply(f)
            self._frame = self._state_frame()
            self._send_state()
            return
        d = P.seq_diff(f.ack, self.seq)
        if d > 0:
            self.rejected["ack_ahead"] += 1  # answers a state the board has not sent
            return
        self._last_cmd_wall = time.monotonic()
        if self.lockstep and not self.free_running:
            if d == 0:
                self._apply(f)
                self.tick()
            else:  # a retransmission: the gateway missed the state that answered it
                self._send_state()
            return
        self._apply(f)  # on the board clock: the newest command acts from the next cycle
        if self.lockstep and d == 0:
            self.log(f"commands answer the current state again at board time {self.t_us * 1e-6:.6f} s: lockstep")
            self.free_running = False
            self.tick()

    def _apply(self, f: P.CommandFrame) -> None:
        t = self.cal.torque_from_dac(f.dac)
        enable = bool(f.flags & P.CMD_ENABLE)
        if enable != (self.cmd is not None and bool(self.cmd.flags & P.CMD_ENABLE)):
            self.log(f"motors {'on' if enable else 'off'} by command at board time {self.t_us * 1e-6:.6f} s")
        self.cmd = _Command(f.seq, f.flags, (t[0], t[1]), self.t_us)
        self.cmd_ack = f.seq
        if self.watchdog:
            self.log(f"commands back at board time {self.t_us * 1e-6:.6f} s: watchdog cleared")
            self.watchdog = False
        if self.estop_latched and not self.estop_pressed and not f.flags & P.CMD_ENABLE:
            self.estop_latched = False
            self.log("e-stop reset")

    # ---------------------------------------------------------------- main loop
    def _recv(self, timeout: float) -> None:
        try:
            if timeout <= 0:
                self.sock.setblocking(False)
            else:
                self.sock.settimeout(timeout)
            n, addr = self.sock.recvfrom_into(self._buf)
        except (TimeoutError, BlockingIOError):
            return
        except OSError:
            return
        self.handle(self._view[:n], addr)

    def run(self, duration: float = 0.0) -> None:
        """Serve until ``duration`` [s] of board time (0: until SIGTERM/SIGINT)."""
        end_us = round(duration * 1e6) if duration > 0 else None
        mode = "lockstep" if self.lockstep else "realtime"
        self.log(
            f"listening on {self.address[0]}:{self.address[1]} ({mode}, watchdog {WATCHDOG_US / 1000:g} ms, "
            f"lockstep timeout {self.lockstep_timeout:g} s) pid={os.getpid()}"
        )
        next_tick = time.monotonic()
        while end_us is None or self.t_us < end_us:
            if self.pending_estop is not None:
                pressed, self.pending_estop = self.pending_estop, None
                self.set_estop(pressed)
            now = time.monotonic()
            if self.free_running:
                wait = next_tick - now
                if wait <= 0:
                    self.tick()
                    next_tick += self.dt
                    if now - next_tick > 0.05:  # fell far behind (suspended): restart the schedule
                        self.overruns += 1
                        next_tick = now + self.dt
                    self._recv(0.0)
                    continue
                self._recv(wait)
                if not self.free_running:
                    next_tick = time.monotonic()
                continue
            # lockstep: wait for commands; run on the board clock if they stop after the first one
            if self._last_cmd_wall is not None and now - self._last_cmd_wall > self.lockstep_timeout:
                self.log(
                    f"no command for {self.lockstep_timeout:g} s of wall time at board time "
                    f"{self.t_us * 1e-6:.6f} s: running on the board clock"
                )
                self.free_running = True
                next_tick = now
                continue
            self._recv(0.2)

    def close(self) -> None:
        """Free the FMU and close the socket."""
        self.fmu.close()
        self.sock.close()
        counts = ", ".join(f"{k} {v}" for k, v in sorted(self.rejected.items())) or "none"
        self.log(f"stopped at board time {self.t_us * 1e-6:.6f} s after {self.ticks} cycles; rejected: {counts}")


# ---------------------------------------------------------------------- as a child process
@dataclass
class EmulatorProcess:
    """A running emulator child process: its UDP address and the lines it wrote on stderr."""

    proc: subprocess.Popen[str]
    address: str = ""
    lines: list[str] = field(default_factory=list)

    def wait_for(self, text: str, timeout: float) -> bool:
        """Wait until a stderr line contains ``text`` (or the process ended)."""
        return wait_for_line(self.lines, self.proc, text, timeout)

    def estop(self, pressed: bool) -> None:
        """Press or release the emulated e-stop (SIGUSR1 / SIGUSR2)."""
        self.proc.send_signal(signal.SIGUSR1 if pressed else signal.SIGUSR2)


@contextmanager
def running_emulator(
    deploy: str | Path | None = None,
    *,
    listen: str = "127.0.0.1:0",
    lockstep: bool | None = None,
    seed: int = 0,
    q0: tuple[float, float] | None = None,
    lockstep_timeout: float | None = None,
    key_file: Path | None = None,
    echo: bool = False,
    startup_timeout: float = 60.0,
) -> Iterator[EmulatorProcess]:
    """Start ``python -m leadthrough.board_emulator`` as a child; yield once its UDP port is bound.

    ``listen`` port 0 picks a free port (read it from ``.address``); ``lockstep`` None follows
    the deploy file's mode; ``key_file``: the board key (default: the deploy's ``board.key_file``,
    made if missing); ``echo`` copies its stderr to ours. SIGTERM on exit (SIGKILL after 5 s).
    """
    argv = [sys.executable, "-m", "leadthrough.board_emulator", "--listen", listen, "--seed", str(seed)]
    if deploy is not None:
        argv += ["--deploy", str(deploy)]
    if lockstep is not None:
        argv.append("--lockstep" if lockstep else "--realtime")
    if q0 is not None:
        argv += ["--q0", f"{q0[0]!r},{q0[1]!r}"]
    if lockstep_timeout is not None:
        argv += ["--lockstep-timeout", repr(lockstep_timeout)]
    if key_file is not None:
        argv += ["--key-file", str(key_file)]
    proc = subprocess.Popen(
        argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    emu = EmulatorProcess(proc)
    ready = threading.Event()

    def _reader() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            emu.lines.append(line.rstrip())
            if echo:
                print(line, end="", file=sys.stderr, flush=True)
            m = READY.search(line)
            if m and not ready.is_set():
                emu.address = f"{m.group(1)}:{m.group(2)}"
                ready.set()
        ready.set()

    threading.Thread(target=_reader, daemon=True).start()
    try:
        if not ready.wait(startup_timeout) or not emu.address:
            raise RuntimeError("board emulator did not start:\n" + "\n".join(emu.lines[-20:]))
        yield emu
    finally:
        terminate(proc, 5.0, kill_wait=None)
