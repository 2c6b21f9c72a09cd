"""Wire protocol of the robot's board (docs/board-protocol.md): frames, CRC, encode and decode.

Pure functions over ``bytes``. Every frame is one UDP datagram, little-endian::

    magic u16 = 0x544C ("LT")  version u8 = 1  type u8  ...body...  crc u16

with the CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor) of every
byte before it. :func:`decode` never raises anything but :class:`FrameError` (whose
``reason`` is one of :data:`REASONS`), whatever the bytes; a frame it accepts re-encodes to
exactly the same bytes.

Frame types: ``STATE`` (board -> PC, each board cycle), ``COMMAND`` (PC -> board),
and, simulation only, ``HAND`` (the simulated operator's hand, PC -> emulator), ``ESTOP``
(press or release the emulated e-stop button) and ``TRUTH`` (the FMU's ground truth for a
state, emulator -> PC, sent just before that state frame).
"""

from __future__ import annotations

import binascii
import math
import struct
from dataclasses import dataclass
from functools import lru_cache
from typing import Final, Literal

MAGIC: Final = 0x544C  # b"LT" on the wire
VERSION: Final = 1
STATE: Final = 0x01
COMMAND: Final = 0x02
HAND: Final = 0x48  # "H", simulation only
ESTOP: Final = 0x45  # "E", simulation only
TRUTH: Final = 0x54  # "T", simulation only (emulator -> PC)
NO_ACK: Final = 0xFFFF_FFFF  # command.ack: acknowledges no state (a sync request); state.cmd_ack: no command yet
SEQ_MOD: Final = 1 << 32
MAX_JOINTS: Final = 16
MAX_FORCE: Final = 6

# status bits of a state frame
ST_ENABLED: Final = 1 << 0  # motor power on
ST_BRAKE: Final = 1 << 1  # holding brakes engaged
ST_ESTOP: Final = 1 << 2  # e-stop pressed, or released but not yet reset
ST_WATCHDOG: Final = 1 << 3  # command watchdog tripped (latched until a command with enable clear)
ST_FAULT: Final = 1 << 4  # board fault (motors off, brake on)
ST_END_STOP: Final = 1 << 5  # a joint touches its hard end stop
ST_ENABLING: Final = 1 << 6  # the handle's enabling switch is held
STATUS_MASK: Final = 0x7F

# flag bits of a command frame
CMD_ENABLE: Final = 1 << 0
CMD_BRAKE: Final = 1 << 1
CMD_MASK: Final = 0x03

Reason = Literal["length", "magic", "crc", "version", "type", "value"]
REASONS: Final[tuple[Reason, ...]] = ("length", "magic", "crc", "version", "type", "value")

_PRE = struct.Struct("<HBB")  # magic, version, type
_STATE_HEAD = struct.Struct("<HBBIQIHBB")  # + seq, time_us, cmd_ack, status, n_joints, n_force
_CMD_HEAD = struct.Struct("<HBBIIHBB")  # + seq, ack, flags, n_joints, reserved
_HAND = struct.Struct("<HBBIIH4d")  # + seq, for_state, flags (bit 0 engaged), anchor x y [m], velocity x y [m/s]
_ESTOP = struct.Struct("<HBBIB")  # + seq, pressed
_TRUTH = struct.Struct("<HBBI6d")  # + state seq, tool x y [m], contact force x y [N], qd 1 2 [rad/s]
_CRC = struct.Struct("<H")
MIN_LEN: Final = _PRE.size + _CRC.size


class FrameError(ValueError):
    """A datagram that is not a valid frame; ``reason`` says why (one of :data:`REASONS`)."""

    def __init__(self, reason: Reason, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason: Reason = reason


def crc16(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (check value: ``crc16(b"123456789") == 0x29B1``)."""
    return binascii.crc_hqx(data, 0xFFFF)


@dataclass(frozen=True, slots=True)
class StateFrame:
    """Board -> PC, once per board cycle.

    seq: state sequence number (u32, +1 per board cycle); time_us: board time [us] (u64);
    cmd_ack: sequence of the newest command the board accepted (NO_ACK: none yet);
    status: ST_* bits; encoders: encoder counts per joint (i32); forces: force-sensor ADC
    counts per axis (i32).
    """

    seq: int
    time_us: int
    cmd_ack: int
    status: int
    encoders: tuple[int, ...]
    forces: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class CommandFrame:
    """PC -> board: seq: command sequence (u32, +1 per frame sent); ack: the state sequence this
    command answers (NO_ACK: a sync request, which steps nothing); flags: CMD_* bits; dac: DAC
    torque counts per joint (i16)."""

    seq: int
    ack: int
    flags: int
    dac: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class HandFrame:
    """PC -> emulator only (simulation): the simulated operator's hand for the step after state
    ``for_state``: anchor [m] and velocity [m/s] in the base frame, engaged (gripping)."""

    seq: int
    for_state: int
    engaged: bool
    anchor: tuple[float, float]
    velocity: tuple[float, float]


@dataclass(frozen=True, slots=True)
class EstopFrame:
    """Anyone -> emulator only (simulation): press (True) or release (False) the e-stop button."""

    seq: int
    pressed: bool


@dataclass(frozen=True, slots=True)
class TruthFrame:
    """Emulator -> PC only (simulation): the FMU's ground truth for state ``seq``: tool point [m]
    and hand contact force [N] in the base frame, exact joint velocities [rad/s]."""

    seq: int
    ee: tuple[float, float]
    contact_force: tuple[float, float]
    qd: tuple[float, float]


Frame = StateFrame | CommandFrame | HandFrame | EstopFrame | TruthFrame


@lru_cache(maxsize=64)
def _state_struct(n_joints: int, n_force: int) -> struct.Struct:
    return struct.Struct(f"<HBBIQIHBB{n_joints}i{n_force}i")


@lru_cache(maxsize=64)
def _cmd_struct(n_joints: int) -> struct.Struct:
    return struct.Struct(f"<HBBIIHBB{n_joints}h")


def state_size(n_joints: int, n_force: int) -> int:
    """Length [bytes] of a state frame."""
    return _state_struct(n_joints, n_force).size + _CRC.size


def command_size(n_joints: int) -> int:
    """Length [bytes] of a command frame."""
    return _cmd_struct(n_joints).size + _CRC.size


def _seal(body: bytes) -> bytes:
    return body + _CRC.pack(binascii.crc_hqx(body, 0xFFFF))


# ---------------------------------------------------------------------- encode
def encode_state(f: StateFrame) -> bytes:
    """Bytes of a state frame (raises struct.error or ValueError for out-of-range fields)."""
    nj, nf = len(f.encoders), len(f.forces)
    if not (1 <= nj <= MAX_JOINTS and 1 <= nf <= MAX_FORCE) or f.status & ~STATUS_MASK:
        raise ValueError("state frame: 1..16 joints, 1..6 force axes, known status bits only")
    body = _state_struct(nj, nf).pack(
        MAGIC, VERSION, STATE, f.seq, f.time_us, f.cmd_ack, f.status, nj, nf, *f.encoders, *f.forces
    )
    return _seal(body)


def encode_command(f: CommandFrame) -> bytes:
    """Bytes of a command frame (raises struct.error or ValueError for out-of-range fields)."""
    nj = len(f.dac)
    if not 1 <= nj <= MAX_JOINTS or f.flags & ~CMD_MASK:
        raise ValueError("command frame: 1..16 joints, known flag bits only")
    return _seal(_cmd_struct(nj).pack(MAGIC, VERSION, COMMAND, f.seq, f.ack, f.flags, nj, 0, *f.dac))


def encode_hand(f: HandFrame) -> bytes:
    """Bytes of a (simulation-only) hand frame; the floats must be finite."""
    vals = (*f.anchor, *f.velocity)
    if not all(math.isfinite(v) for v in vals):
        raise ValueError("hand frame: anchor and velocity must be finite")
    return _seal(_HAND.pack(MAGIC, VERSION, HAND, f.seq, f.for_state, int(f.engaged), *vals))


def encode_estop(f: EstopFrame) -> bytes:
    """Bytes of a (simulation-only) e-stop frame."""
    return _seal(_ESTOP.pack(MAGIC, VERSION, ESTOP, f.seq, int(f.pressed)))


def encode_truth(f: TruthFrame) -> bytes:
    """Bytes of a (simulation-only) truth frame; the floats must be finite."""
    vals = (*f.ee, *f.contact_force, *f.qd)
    if not all(math.isfinite(v) for v in vals):
        raise ValueError("truth frame: values must be finite")
    return _seal(_TRUTH.pack(MAGIC, VERSION, TRUTH, f.seq, *vals))


def encode(f: Frame) -> bytes:
    """Bytes of any frame."""
    if isinstance(f, TruthFrame):
        return encode_truth(f)
    if isinstance(f, StateFrame):
        return encode_state(f)
    if isinstance(f, CommandFrame):
        return encode_command(f)
    if isinstance(f, HandFrame):
        return encode_hand(f)
    return encode_estop(f)


# ---------------------------------------------------------------------- decode
def _check(data: bytes | bytearray | memoryview) -> int:
    """Checks common to all frames; returns the frame type."""
    n = len(data)
    if n < MIN_LEN:
        raise FrameError("length", f"{n} bytes, a frame has at least {MIN_LEN}")
    magic, version, ftype = _PRE.unpack_from(data)
    if magic != MAGIC:
        raise FrameError("magic", f"magic 0x{magic:04x}, expected 0x{MAGIC:04x}")
    (crc,) = _CRC.unpack_from(data, n - 2)
    if binascii.crc_hqx(memoryview(data)[: n - 2], 0xFFFF) != crc:
        raise FrameError("crc", "CRC mismatch")
    if version != VERSION:
        raise FrameError("version", f"protocol version {version}, this side speaks {VERSION}")
    return int(ftype)


def decode_state(data: bytes | bytearray | memoryview) -> StateFrame:
    """A state frame, or :class:`FrameError`."""
    ftype = _check(data)
    if ftype != STATE:
        raise FrameError("type", f"frame type 0x{ftype:02x}, expected a state frame")
    return _state(data)


def _state(data: bytes | bytearray | memoryview) -> StateFrame:
    n = len(data)
    if n < _STATE_HEAD.size + _CRC.size:
        raise FrameError("length", f"state frame of {n} bytes")
    nj, nf = data[_STATE_HEAD.size - 2], data[_STATE_HEAD.size - 1]
    if not (1 <= nj <= MAX_JOINTS and 1 <= nf <= MAX_FORCE) or n != state_size(nj, nf):
        raise FrameError("length", f"state frame of {n} bytes for {nj} joints and {nf} force axes")
    v = _state_struct(nj, nf).unpack_from(data)
    status = v[6]
    if status & ~STATUS_MASK:
        raise FrameError("value", f"unknown status bits 0x{status:04x}")
    return StateFrame(v[3], v[4], v[5], status, tuple(v[9 : 9 + nj]), tuple(v[9 + nj :]))


def _command(data: bytes | bytearray | memoryview) -> CommandFrame:
    n = len(data)
    if n < _CMD_HEAD.size + _CRC.size:
        raise FrameError("length", f"command frame of {n} bytes")
    nj = data[_CMD_HEAD.size - 2]
    if not 1 <= nj <= MAX_JOINTS or n != command_size(nj):
        raise FrameError("length", f"command frame of {n} bytes for {nj} joints")
    v = _cmd_struct(nj).unpack_from(data)
    if v[5] & ~CMD_MASK or v[7] != 0:
        raise FrameError("value", f"unknown flag bits 0x{v[5]:04x} or reserved byte {v[7]}")
    return CommandFrame(v[3], v[4], v[5], tuple(v[8:]))


def _hand(data: bytes | bytearray | memoryview) -> HandFrame:
    if len(data) != _HAND.size + _CRC.size:
        raise FrameError("length", f"hand frame of {len(data)} bytes, expected {_HAND.size + _CRC.size}")
    v = _HAND.unpack_from(data)
    if v[5] & ~1 or not all(math.isfinite(x) for x in v[6:10]):
        raise FrameError("value", "hand frame: unknown flag bits or a non-finite value")
    return HandFrame(v[3], v[4], bool(v[5]), (v[6], v[7]), (v[8], v[9]))


def _estop(data: bytes | bytearray | memoryview) -> EstopFrame:
    if len(data) != _ESTOP.size + _CRC.size:
        raise FrameError("length", f"e-stop frame of {len(data)} bytes, expected {_ESTOP.size + _CRC.size}")
    v = _ESTOP.unpack_from(data)
    if v[4] > 1:
        raise FrameError("value", f"e-stop frame: pressed = {v[4]}")
    return EstopFrame(v[3], bool(v[4]))


def _truth(data: bytes | bytearray | memoryview) -> TruthFrame:
    if len(data) != _TRUTH.size + _CRC.size:
        raise FrameError("length", f"truth frame of {len(data)} bytes, expected {_TRUTH.size + _CRC.size}")
    v = _TRUTH.unpack_from(data)
    if not all(math.isfinite(x) for x in v[4:10]):
        raise FrameError("value", "truth frame: a non-finite value")
    return TruthFrame(v[3], (v[4], v[5]), (v[6], v[7]), (v[8], v[9]))


def decode(data: bytes | bytearray | memoryview) -> Frame:
    """Any frame, or :class:`FrameError` (never another exception, whatever ``data`` holds)."""
    ftype = _check(data)
    if ftype == STATE:
        return _state(data)
    if ftype == COMMAND:
        return _command(data)
    if ftype == HAND:
        return _hand(data)
    if ftype == ESTOP:
        return _estop(data)
    if ftype == TRUTH:
        return _truth(data)
    raise FrameError("type", f"unknown frame type 0x{ftype:02x}")


# ---------------------------------------------------------------------- sequence numbers
def seq_diff(new: int, old: int) -> int:
    """Signed distance ``new - old`` of two u32 sequence numbers (RFC 1982 serial arithmetic)."""
    d = (new - old) % SEQ_MOD
    return d - SEQ_MOD if d >= SEQ_MOD // 2 else d


class SequenceFilter:
    """Accepts only frames newer than the newest accepted one; counts duplicates, out-of-order
    frames and the frames lost in between (sequence gaps)."""

    def __init__(self) -> None:
        self.last: int | None = None
        self.accepted = 0
        self.duplicate = 0
        self.out_of_order = 0
        self.lost = 0

    def reset(self) -> None:
        """Forget the newest sequence (the other side restarted); the counters stay."""
        self.last = None

    def accept(self, seq: int) -> Literal["ok", "duplicate", "out_of_order"]:
        """Classify ``seq``; on "ok" it becomes the newest and any gap is counted as lost."""
        if self.last is not None:
            d = seq_diff(seq, self.last)
            if d == 0:
                self.duplicate += 1
                return "duplicate"
            if d < 0:
                self.out_of_order += 1
                return "out_of_order"
            self.lost += d - 1
        self.last = seq
        self.accepted += 1
        return "ok"
