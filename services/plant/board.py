"""Board plant: the gateway between the plant node and the robot's board (docs/board-protocol.md).

:class:`BoardPlant` implements :class:`~services.plant.interface.Plant` over UDP: it turns
the board's state frames into :class:`PlantReading` (SI units, through the robot YAML's
``board:`` calibration) and each :class:`Actuation` into a command frame.

* **lockstep**: ``step`` sends the command answering state k and waits for the board's state
  that applied it (retransmitting every ``RETRY`` s, for at most ``timeouts.lockstep_wait``):
  the board's cycle is the clock.
* **realtime**: ``step`` sends the command and takes the newest state frame the board sent (the
  board runs on its own 1 kHz clock), waiting up to ``REALTIME_WAIT`` for one.

The link is authenticated (protocol version 3): the gateway opens a session with the board's
pre-shared key (``board.key_file``) and every frame carries an HMAC tag of the session key.
Frames of another session, bad tags, wrong version, length or shape, duplicate and out-of-order frames are rejected and
counted, sequence gaps are counted as lost frames, and each kind is reported as an Event
(the first at once, then at most one per ``EVENT_INTERVAL`` with the totals). A board that sends
no valid frame for ``LINK_TIMEOUT`` (realtime) or ``lockstep_wait`` (lockstep) makes the reading
a fault (motors reported off) and opens a new session until it answers again. With ``board.emulator`` the simulated
operator's hand goes to the board as well (simulation-only HAND frames).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Literal

from contracts import board as P  # noqa: N812
from services.common.config import ConfigError
from services.common.deploy import BoardConfig, LoadedDeploy
from services.common.robot import RobotConfig
from services.plant.board_link import BoardClient, BoardKeyError, board_key
from services.plant.calibration import Calibration
from services.plant.interface import HandInput, PlantReading
from services.plant.watchdog import Actuation

EventSink = Callable[..., None]  # event(kind, *, t=..., detail=...), as Node.event
LogSink = Callable[[str], None]

STARTUP_TIMEOUT = 30.0  # s of wall time to wait for the board's first state frame
SYNC_INTERVAL = 0.1  # s between sync requests while waiting for it
RETRY = 0.2  # s of wall time before a lockstep command is sent again (a loaded machine stalls ~50 ms)
REALTIME_WAIT = 0.003  # s to wait for a fresh state frame in realtime
LINK_TIMEOUT = 0.05  # s without a valid frame (realtime) before the link counts as lost
EVENT_INTERVAL = 1.0  # s of wall time between Events of one kind
_RELEASED = HandInput((0.0, 0.0), (0.0, 0.0), False)


class BoardPlant:
    """The plant in board mode: a UDP link to the board (or its emulator) at ``board.address``.

    ``event`` and ``log`` are where it reports (the plant node passes its ``Node.event`` and
    ``Node.log``); the gateway knows nothing of the bus.
    """

    source: Literal["fmu", "board"] = "board"

    def __init__(self, deploy: LoadedDeploy, robot: RobotConfig, dt: float, event: EventSink, log: LogSink) -> None:
        d = deploy.deploy
        cfg = d.board or BoardConfig()
        self.deploy_path = deploy.path
        self.event = event
        self.log = log
        self.dt = dt
        self.needs_hand = cfg.emulator
        self.lockstep = d.mode == "lockstep"
        self.link_wait = d.timeouts.lockstep_wait
        self.cal = Calibration.from_robot(robot)
        if self.cal.dof != robot.dof:
            raise ValueError(f"board calibration has {self.cal.dof} joints, the robot {robot.dof}")
        try:
            psk = board_key(deploy.board_key_path, create=cfg.emulator)
        except BoardKeyError as exc:
            raise ConfigError(f"{deploy.path}: board.key_file: {exc}") from exc
        self.client = BoardClient(cfg.address, robot.dof, psk, 2, on_reject=self._on_reject)
        self._hello_at = 0.0  # wall time of the newest HELLO
        self.retransmits = 0
        self.late = 0
        self.link_losses = 0
        self._link_lost = False
        self._reported: dict[str, tuple[float, int]] = {}  # kind -> (wall time, count) of the last Event
        self._lost_seen = 0
        self._prev: P.StateFrame | None = None
        self._prev_q: tuple[float, ...] = ()
        self._last_rx = time.monotonic()
        try:
            frame = self._sync(STARTUP_TIMEOUT)
        except BaseException:
            self.client.close()
            raise
        self._frame = frame
        self._reading = self._take(frame)

    # ---------------------------------------------------------------- events
    def _report(
        self, kind: Literal["invalid_input", "deadline_miss", "fault"], key: str, total: int, text: str
    ) -> None:
        now = time.monotonic()
        last = self._reported.get(key)
        if last is not None and now - last[0] < EVENT_INTERVAL:
            return
        self._reported[key] = (now, total)
        t = self._prev.time_us / 1e6 if self._prev is not None else 0.0
        self.event(kind, t=t, detail=f"board: {text} (total {total})"[:1000])

    def _on_reject(self, reason: str, detail: str) -> None:
        self._report("invalid_input", reason, self.client.receiver.rejected[reason], f"rejected frame, {detail}")

    # ---------------------------------------------------------------- frames -> readings
    def _take(self, f: P.StateFrame) -> PlantReading:
        """Reading from an accepted state frame (velocity: encoder difference over board time)."""
        self._last_rx = time.monotonic()
        lost = self.client.receiver.lost
        if lost > self._lost_seen:
            self._report(
                "deadline_miss", "lost", lost, f"{lost - self._lost_seen} state frame(s) lost before seq {f.seq}"
            )
            self._lost_seen = lost
        q = self.cal.q_from_counts(f.encoders)
        prev = self._prev
        if prev is not None and f.time_us > prev.time_us:
            span = (f.time_us - prev.time_us) / 1e6
            qd = tuple((a - b) / span for a, b in zip(q, self._prev_q, strict=True))
        else:
            qd = (0.0,) * len(q)
        self._prev, self._prev_q, self._frame = f, q, f
        s = f.status
        if self._link_lost:
            self._link_lost = False
            self.event("fault", t=f.time_us / 1e6, detail=f"board: link back at state seq {f.seq}")
        self._reading = PlantReading(
            t=f.time_us / 1e6,
            q=q,
            qd=qd,
            force_raw=self.cal.force_from_adc(f.forces),
            enabled=bool(s & P.ST_ENABLED),
            brake=bool(s & P.ST_BRAKE),
            end_stop=bool(s & P.ST_END_STOP),
            enabling=bool(s & P.ST_ENABLING),
            estop=bool(s & P.ST_ESTOP),
            watchdog=bool(s & P.ST_WATCHDOG),
            fault=bool(s & P.ST_FAULT),
        )
        tr = self.client.truth
        if tr is not None and tr.seq == f.seq:  # simulation only: the emulator's FMU truth
            self._reading.ee, self._reading.contact_force, self._reading.qd_true = tr.ee, tr.contact_force, tr.qd
        return self._reading

    def _lose_link(self, why: str) -> PlantReading:
        """The board is silent: a fault reading (motors reported off), and accept any sequence next."""
        if not self._link_lost:
            self._link_lost = True
            self.link_losses += 1
            self.event("fault", t=self._reading.t, detail=f"board: {why}; its watchdog has the motors off")
        self.client.receiver.filter.reset()  # a rebooted board starts its sequence afresh
        self._rehello()  # and has forgotten the session
        self._prev = None
        self._reading = replace(self._reading, enabled=False, brake=True, fault=True, qd=(0.0,) * len(self._reading.q))
        return self._reading

    def _rehello(self) -> None:
        """Ask for a new session, at most every SYNC_INTERVAL (the board may have rebooted)."""
        now = time.monotonic()
        if now - self._hello_at >= SYNC_INTERVAL:
            self._hello_at = now
            self.client.hello()

    def _sync(self, timeout: float) -> P.StateFrame:
        deadline = time.monotonic() + timeout
        zero = (0,) * self.cal.dof
        while time.monotonic() < deadline:
            if self.client.session is None:  # open a session first: HELLO until the board's WELCOME
                self._rehello()
                self.client.receive(min(SYNC_INTERVAL, max(0.0, deadline - time.monotonic())))
                continue
            if self.needs_hand:  # the emulator: a released hand, so it sends the FMU's truth too
                self.client.send_hand(0, False, (0.0, 0.0), (0.0, 0.0))
            self.client.send_command(P.NO_ACK, zero, False, True)
            f = self.client.receive(min(SYNC_INTERVAL, max(0.0, deadline - time.monotonic())))
            if f is not None:
                return f
        host, port = self.client.address
        raise RuntimeError(
            f"{self.deploy_path}: board: no "
            + ("state frame" if self.client.session is not None else "session (WELCOME)")
            + f" from {host}:{port} within {timeout:g} s (is the board on, or `leadthrough board-emulator` "
            f"running, with the same board.key_file and protocol version {P.VERSION}?)"
        )

    # ---------------------------------------------------------------- Plant interface
    def reading(self) -> PlantReading:
        """The newest sample. Realtime: the newest frame the board has sent meanwhile (it streams
        at 1 kHz), never the start-up frame: that frame's board time is stale by as long as the
        plant node's start-up waits, and every node's run clock, set by the first state, would
        then drop the fresh states as "time ahead" for the whole run."""
        if not self.lockstep:
            f = self.client.drain()
            if f is not None:
                return self._take(f)
        return self._reading

    def _send(self, ack: int, act: Actuation, hand: HandInput | None) -> int:
        if self.needs_hand:
            h = hand or _RELEASED
            self.client.send_hand(ack, h.engaged, h.anchor, h.velocity)
        torque = tuple(t if math.isfinite(t) else 0.0 for t in act.torque)
        return self.client.send_command(ack, self.cal.dac_from_torque(torque), act.enable, act.brake)

    def step(self, act: Actuation, hand: HandInput | None) -> PlantReading:
        """Send ``act`` (and the simulated hand) answering the newest state; return the next one."""
        ack = self._frame.seq
        first = self._send(ack, act, hand)
        if not self.lockstep:
            f = self.client.drain() or self.client.receive(REALTIME_WAIT)
            if f is not None:
                return self._take(f)
            self.late += 1
            if time.monotonic() - self._last_rx > LINK_TIMEOUT:
                return self._lose_link(f"no valid state frame for {LINK_TIMEOUT * 1000:g} ms")
            return self._reading
        now = time.monotonic()
        deadline, retry_at = now + self.link_wait, now + RETRY
        while True:  # bounded by the deadline
            f = self.client.receive(max(0.0, min(retry_at, deadline) - time.monotonic()))
            now = time.monotonic()
            if f is not None:
                self._take(f)
                if f.cmd_ack != P.NO_ACK and P.seq_diff(f.cmd_ack, first) >= 0:
                    return self._reading
            if now >= deadline:
                break
            if now >= retry_at:
                self.retransmits += 1
                self._report("deadline_miss", "retransmit", self.retransmits, f"no answer to command for state {ack}")
                self._send(ack, act, hand)
                retry_at = now + RETRY
        return self._lose_link(f"no answer to the command for state {ack} within {self.link_wait:g} s")

    def close(self) -> None:
        """Tell the board motors off and brake on (a sync request, no step), then close the socket."""
        try:
            self.client.send_command(P.NO_ACK, (0,) * self.cal.dof, False, True)
        finally:
            r = self.client.receiver
            rejected = ", ".join(f"{k} {v}" for k, v in sorted(r.rejected.items())) or "none"
            self.log(
                f"board link: {r.accepted} state frames, lost {r.lost}, rejected: {rejected}, "
                f"retransmits {self.retransmits}, late {self.late}, link losses {self.link_losses}"
            )
            self.client.close()
