"""Wire protocol of the robot's board (docs/board-protocol.md, version 3): frames, tags, encode and decode.

Pure functions over ``bytes``. Every frame is one UDP datagram, little-endian::

    magic u16 = 0x544C ("LT")  version u8 = 3  type u8  session u32  ...body...  tag[16]

``tag`` is HMAC-SHA256 (RFC 2104, the standard library's ``hmac``) of every byte before it,
truncated to 16 bytes (128 bits; RFC 2104 section 5, NIST SP 800-107 allow truncation to no less
than half the output). Frames of a session (STATE, COMMAND, HAND, TRUTH, ESTOP) are tagged with
the session key :func:`session_key`; HELLO and WELCOME frames with the board's pre-shared key.
:func:`decode` never raises anything but :class:`FrameError` (whose ``reason`` is one of
:data:`REASONS`), whatever the bytes; a frame it accepts re-encodes to exactly the same bytes.

Frame types: ``HELLO`` (PC -> board: open a session), ``WELCOME`` (board -> PC: the session),
``STATE`` (board -> PC, each board cycle), ``COMMAND`` (PC -> board), ``ESTOP`` (press or
release the e-stop button; a press is honoured even untagged, see :func:`estop_press`; a release
only if tagged with the bound session's key and newer than every e-stop frame the board took in
that session, so a recorded release never acts again), and, simulation only, ``HAND``
(the simulated operator's hand, PC -> emulator) and ``TRUTH`` (the FMU's ground truth for a
state, emulator -> PC, sent just before that state frame).
"""

from __future__ import annotations

import hashlib
import hmac
import math
import os
import struct
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Final, Literal

MAGIC: Final = 0x544C  # b"LT" on the wire
#: 3: ESTOP frames are tagged with the session key and a release is taken only fresh in the bound
#: session (2 tagged them with the pre-shared key: a captured release replayed forever); 2 and 1 are refused.
VERSION: Final = 3
STATE: Final = 0x01
COMMAND: Final = 0x02
HELLO: Final = 0x10
WELCOME: Final = 0x11
HAND: Final = 0x48  # "H", simulation only
ESTOP: Final = 0x45  # "E"
TRUTH: Final = 0x54  # "T", simulation only (emulator -> PC)
#: Frames tagged with the pre-shared key; all others (ESTOP included) with their session's key.
PSK_TYPES: Final = frozenset({HELLO, WELCOME})
TYPES: Final = frozenset({STATE, COMMAND, HELLO, WELCOME, HAND, ESTOP, TRUTH})
NO_ACK: Final = 0xFFFF_FFFF  # command.ack: acknowledges no state (a sync request); state.cmd_ack: no command yet
NO_SESSION: Final = 0  # the session field of HELLO frames (and of ESTOP presses sent outside a session)
SEQ_MOD: Final = 1 << 32
#: A session carries at most this many frames per direction and kind: sequence numbers then never
#: wrap within one key, so a recorded frame can never be new again (the gateway opens a new session first).
SESSION_FRAMES: Final = 1 << 31
MAX_JOINTS: Final = 16
MAX_FORCE: Final = 6
KEY_BYTES: Final = 32  # pre-shared and session keys [bytes]
NONCE_BYTES: Final = 16
TAG_BYTES: Final = 16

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

Reason = Literal["length", "magic", "version", "type", "session", "auth", "value"]
REASONS: Final[tuple[Reason, ...]] = ("length", "magic", "version", "type", "session", "auth", "value")

_PRE = struct.Struct("<HBBI")  # magic, version, type, session
_STATE_HEAD = struct.Struct("<HBBIIQIHBB")  # + seq, time_us, cmd_ack, status, n_joints, n_force
_CMD_HEAD = struct.Struct("<HBBIIIHBB")  # + seq, ack, flags, n_joints, reserved
_HELLO = struct.Struct(f"<HBBI{NONCE_BYTES}s")  # + gateway nonce
_WELCOME = struct.Struct(f"<HBBI{NONCE_BYTES}s{NONCE_BYTES}s")  # + gateway nonce, board nonce
_HAND = struct.Struct("<HBBIIIH4d")  # + seq, for_state, flags (bit 0 engaged), anchor x y [m], velocity x y [m/s]
_ESTOP = struct.Struct("<HBBIIB")  # + seq, pressed
_TRUTH = struct.Struct("<HBBII6d")  # + state seq, tool x y [m], contact force x y [N], qd 1 2 [rad/s]
MIN_LEN: Final = _PRE.size + TAG_BYTES
_KDF_LABEL: Final = b"leadthrough board v2 session key"


class FrameError(ValueError):
    """A datagram that is not a valid frame; ``reason`` says why (one of :data:`REASONS`)."""

    def __init__(self, reason: Reason, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason: Reason = reason


def tag(key: bytes, data: bytes | bytearray | memoryview) -> bytes:
    """The 16-byte tag of ``data``: HMAC-SHA256 under ``key``, truncated."""
    return hmac.digest(key, data, hashlib.sha256)[:TAG_BYTES]


def session_key(psk: bytes, session: int, gw_nonce: bytes, board_nonce: bytes) -> bytes:
    """The key of one session: HMAC-SHA256(psk, label | session | gateway nonce | board nonce).

    Both nonces are fresh random numbers, so no two sessions share a key and frames recorded in
    one session fail the tag check in every other."""
    return hmac.digest(psk, _KDF_LABEL + session.to_bytes(4, "little") + gw_nonce + board_nonce, hashlib.sha256)


def new_nonce() -> bytes:
    """A fresh random nonce (the operating system's CSPRNG)."""
    return os.urandom(NONCE_BYTES)


def new_session_id() -> int:
    """A fresh random session number, never :data:`NO_SESSION`."""
    while True:
        sid = int.from_bytes(os.urandom(4), "little")
        if sid != NO_SESSION:
            return sid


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
    """PC -> board: seq: command sequence of the session (u32, 0 first, +1 per frame sent); ack:
    the state sequence this command answers (NO_ACK: a sync request, which steps nothing);
    flags: CMD_* bits; dac: DAC torque counts per joint (i16)."""

    seq: int
    ack: int
    flags: int
    dac: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class HelloFrame:
    """PC -> board: open a session; ``nonce`` is the gateway's fresh random number."""

    nonce: bytes


@dataclass(frozen=True, slots=True)
class WelcomeFrame:
    """Board -> PC: the session ``session`` answering the HELLO with ``gw_nonce``; ``board_nonce``
    is the board's fresh random number (both go into :func:`session_key`)."""

    session: int
    gw_nonce: bytes
    board_nonce: bytes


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
    """Anyone -> board: press (True) or release (False) the e-stop button (the emulator's; a
    real board's button is wired, this frame is a remote stop).

    seq: e-stop sequence of the session (u32, 0 first, +1 per e-stop frame sent). A press acts
    whatever its tag and sequence; a release only tagged with the bound session's key and with a
    sequence newer than every e-stop frame the board accepted in that session."""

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


Frame = StateFrame | CommandFrame | HelloFrame | WelcomeFrame | HandFrame | EstopFrame | TruthFrame


@lru_cache(maxsize=64)
def _state_struct(n_joints: int, n_force: int) -> struct.Struct:
    return struct.Struct(f"<HBBIIQIHBB{n_joints}i{n_force}i")


@lru_cache(maxsize=64)
def _cmd_struct(n_joints: int) -> struct.Struct:
    return struct.Struct(f"<HBBIIIHBB{n_joints}h")


def state_size(n_joints: int, n_force: int) -> int:
    """Length [bytes] of a state frame."""
    return _state_struct(n_joints, n_force).size + TAG_BYTES


def command_size(n_joints: int) -> int:
    """Length [bytes] of a command frame."""
    return _cmd_struct(n_joints).size + TAG_BYTES


def _seal(body: bytes, key: bytes) -> bytes:
    return body + tag(key, body)


# ---------------------------------------------------------------------- encode
def encode_state(f: StateFrame, key: bytes, session: int) -> bytes:
    """Bytes of a state frame (raises struct.error or ValueError for out-of-range fields)."""
    nj, nf = len(f.encoders), len(f.forces)
    if not (1 <= nj <= MAX_JOINTS and 1 <= nf <= MAX_FORCE) or f.status & ~STATUS_MASK:
        raise ValueError("state frame: 1..16 joints, 1..6 force axes, known status bits only")
    body = _state_struct(nj, nf).pack(
        MAGIC, VERSION, STATE, session, f.seq, f.time_us, f.cmd_ack, f.status, nj, nf, *f.encoders, *f.forces
    )
    return _seal(body, key)


def encode_command(f: CommandFrame, key: bytes, session: int) -> bytes:
    """Bytes of a command frame (raises struct.error or ValueError for out-of-range fields)."""
    nj = len(f.dac)
    if not 1 <= nj <= MAX_JOINTS or f.flags & ~CMD_MASK:
        raise ValueError("command frame: 1..16 joints, known flag bits only")
    return _seal(_cmd_struct(nj).pack(MAGIC, VERSION, COMMAND, session, f.seq, f.ack, f.flags, nj, 0, *f.dac), key)


def encode_hello(f: HelloFrame, psk: bytes) -> bytes:
    """Bytes of a HELLO frame (tagged with the pre-shared key)."""
    if len(f.nonce) != NONCE_BYTES:
        raise ValueError(f"hello frame: the nonce has {NONCE_BYTES} bytes")
    return _seal(_HELLO.pack(MAGIC, VERSION, HELLO, NO_SESSION, f.nonce), psk)


def encode_welcome(f: WelcomeFrame, psk: bytes) -> bytes:
    """Bytes of a WELCOME frame (tagged with the pre-shared key)."""
    if len(f.gw_nonce) != NONCE_BYTES or len(f.board_nonce) != NONCE_BYTES or f.session == NO_SESSION:
        raise ValueError(f"welcome frame: nonces of {NONCE_BYTES} bytes and a session other than 0")
    return _seal(_WELCOME.pack(MAGIC, VERSION, WELCOME, f.session, f.gw_nonce, f.board_nonce), psk)


def encode_hand(f: HandFrame, key: bytes, session: int) -> bytes:
    """Bytes of a (simulation-only) hand frame; the floats must be finite."""
    vals = (*f.anchor, *f.velocity)
    if not all(math.isfinite(v) for v in vals):
        raise ValueError("hand frame: anchor and velocity must be finite")
    return _seal(_HAND.pack(MAGIC, VERSION, HAND, session, f.seq, f.for_state, int(f.engaged), *vals), key)


def encode_estop(f: EstopFrame, key: bytes, session: int = NO_SESSION) -> bytes:
    """Bytes of an e-stop frame tagged with ``key``, the key of session ``session`` (a press
    outside a session carries :data:`NO_SESSION` and any tag: it is honoured unauthenticated)."""
    return _seal(_ESTOP.pack(MAGIC, VERSION, ESTOP, session, f.seq, int(f.pressed)), key)


def encode_truth(f: TruthFrame, key: bytes, session: int) -> bytes:
    """Bytes of a (simulation-only) truth frame; the floats must be finite."""
    vals = (*f.ee, *f.contact_force, *f.qd)
    if not all(math.isfinite(v) for v in vals):
        raise ValueError("truth frame: values must be finite")
    return _seal(_TRUTH.pack(MAGIC, VERSION, TRUTH, session, f.seq, *vals), key)


def encode(f: Frame, key: bytes, session: int = NO_SESSION) -> bytes:
    """Bytes of any frame: ``key`` is the session key (STATE, COMMAND, HAND, TRUTH, ESTOP) or the
    pre-shared key (HELLO, WELCOME); ``session`` the session number (WELCOME: its own)."""
    if isinstance(f, TruthFrame):
        return encode_truth(f, key, session)
    if isinstance(f, StateFrame):
        return encode_state(f, key, session)
    if isinstance(f, CommandFrame):
        return encode_command(f, key, session)
    if isinstance(f, HandFrame):
        return encode_hand(f, key, session)
    if isinstance(f, HelloFrame):
        return encode_hello(f, key)
    if isinstance(f, WelcomeFrame):
        return encode_welcome(f, key)
    return encode_estop(f, key, session)


# ---------------------------------------------------------------------- decode
def header(data: bytes | bytearray | memoryview) -> tuple[int, int]:
    """(frame type, session) of a datagram after the checks that need no key: length, magic,
    version, known type; raises :class:`FrameError`."""
    n = len(data)
    if n < MIN_LEN:
        raise FrameError("length", f"{n} bytes, a frame has at least {MIN_LEN}")
    magic, version, ftype, session = _PRE.unpack_from(data)
    if magic != MAGIC:
        raise FrameError("magic", f"magic 0x{magic:04x}, expected 0x{MAGIC:04x}")
    if version != VERSION:
        raise FrameError("version", f"protocol version {version}, this side speaks {VERSION}")
    if ftype not in TYPES:
        raise FrameError("type", f"unknown frame type 0x{ftype:02x}")
    return int(ftype), int(session)


def _authentic(data: bytes | bytearray | memoryview, key: bytes | None, session: int) -> None:
    if key is None:
        raise FrameError("session", f"session 0x{session:08x} is not open here")
    n = len(data)
    if not hmac.compare_digest(tag(key, memoryview(data)[: n - TAG_BYTES]), bytes(data[n - TAG_BYTES :])):
        raise FrameError("auth", "tag mismatch (wrong key, session or a corrupted frame)")


def decode_state(data: bytes | bytearray | memoryview, key: bytes | None) -> StateFrame:
    """A state frame tagged with ``key``, or :class:`FrameError`."""
    ftype, session = header(data)
    if ftype != STATE:
        raise FrameError("type", f"frame type 0x{ftype:02x}, expected a state frame")
    _authentic(data, key, session)
    return _state(data)


def _state(data: bytes | bytearray | memoryview) -> StateFrame:
    n = len(data)
    if n < _STATE_HEAD.size + TAG_BYTES:
        raise FrameError("length", f"state frame of {n} bytes")
    nj, nf = data[_STATE_HEAD.size - 2], data[_STATE_HEAD.size - 1]
    if not (1 <= nj <= MAX_JOINTS and 1 <= nf <= MAX_FORCE) or n != state_size(nj, nf):
        raise FrameError("length", f"state frame of {n} bytes for {nj} joints and {nf} force axes")
    v = _state_struct(nj, nf).unpack_from(data)
    status = v[7]
    if status & ~STATUS_MASK:
        raise FrameError("value", f"unknown status bits 0x{status:04x}")
    return StateFrame(v[4], v[5], v[6], status, tuple(v[10 : 10 + nj]), tuple(v[10 + nj :]))


def _command(data: bytes | bytearray | memoryview) -> CommandFrame:
    n = len(data)
    if n < _CMD_HEAD.size + TAG_BYTES:
        raise FrameError("length", f"command frame of {n} bytes")
    nj = data[_CMD_HEAD.size - 2]
    if not 1 <= nj <= MAX_JOINTS or n != command_size(nj):
        raise FrameError("length", f"command frame of {n} bytes for {nj} joints")
    v = _cmd_struct(nj).unpack_from(data)
    if v[6] & ~CMD_MASK or v[8] != 0:
        raise FrameError("value", f"unknown flag bits 0x{v[6]:04x} or reserved byte {v[8]}")
    return CommandFrame(v[4], v[5], v[6], tuple(v[9:]))


def _hello(data: bytes | bytearray | memoryview) -> HelloFrame:
    if len(data) != _HELLO.size + TAG_BYTES:
        raise FrameError("length", f"hello frame of {len(data)} bytes, expected {_HELLO.size + TAG_BYTES}")
    _, _, _, session, nonce = _HELLO.unpack_from(data)
    if session != NO_SESSION:
        raise FrameError("value", "hello frame: session must be 0")
    return HelloFrame(nonce)


def _welcome(data: bytes | bytearray | memoryview) -> WelcomeFrame:
    if len(data) != _WELCOME.size + TAG_BYTES:
        raise FrameError("length", f"welcome frame of {len(data)} bytes, expected {_WELCOME.size + TAG_BYTES}")
    _, _, _, session, gw_nonce, board_nonce = _WELCOME.unpack_from(data)
    if session == NO_SESSION:
        raise FrameError("value", "welcome frame: session 0")
    return WelcomeFrame(session, gw_nonce, board_nonce)


def _hand(data: bytes | bytearray | memoryview) -> HandFrame:
    v = _HAND.unpack_from(data) if len(data) == _HAND.size + TAG_BYTES else None
    if v is None:
        raise FrameError("length", f"hand frame of {len(data)} bytes, expected {_HAND.size + TAG_BYTES}")
    if v[6] & ~1 or not all(math.isfinite(x) for x in v[7:11]):
        raise FrameError("value", "hand frame: unknown flag bits or a non-finite value")
    return HandFrame(v[4], v[5], bool(v[6]), (v[7], v[8]), (v[9], v[10]))


def _estop(data: bytes | bytearray | memoryview) -> EstopFrame:
    v = _ESTOP.unpack_from(data) if len(data) == _ESTOP.size + TAG_BYTES else None
    if v is None:
        raise FrameError("length", f"e-stop frame of {len(data)} bytes, expected {_ESTOP.size + TAG_BYTES}")
    if v[5] > 1:
        raise FrameError("value", f"e-stop frame: pressed = {v[5]}")
    return EstopFrame(v[4], bool(v[5]))


def _truth(data: bytes | bytearray | memoryview) -> TruthFrame:
    v = _TRUTH.unpack_from(data) if len(data) == _TRUTH.size + TAG_BYTES else None
    if v is None:
        raise FrameError("length", f"truth frame of {len(data)} bytes, expected {_TRUTH.size + TAG_BYTES}")
    if not all(math.isfinite(x) for x in v[5:11]):
        raise FrameError("value", "truth frame: a non-finite value")
    return TruthFrame(v[4], (v[5], v[6]), (v[7], v[8]), (v[9], v[10]))


_BODY: dict[int, Callable[[bytes | bytearray | memoryview], Frame]] = {
    STATE: _state,
    COMMAND: _command,
    HELLO: _hello,
    WELCOME: _welcome,
    HAND: _hand,
    ESTOP: _estop,
    TRUTH: _truth,
}


def decode(data: bytes | bytearray | memoryview, key: bytes | None) -> Frame:
    """Any frame whose tag checks under ``key`` (None: its session is not open here), or
    :class:`FrameError` (never another exception, whatever ``data`` holds).

    Order of the checks: length, magic, version, type (:func:`header`), key, tag, the exact
    length for the type, values. Nothing of the body is read before the tag checked."""
    ftype, session = header(data)
    _authentic(data, key, session)
    return _BODY[ftype](data)


def _unverified_estop(data: bytes | bytearray | memoryview) -> EstopFrame | None:
    try:
        ftype, _ = header(data)
        return _estop(data) if ftype == ESTOP else None
    except FrameError:
        return None


def estop_press(data: bytes | bytearray | memoryview) -> bool:
    """True if ``data`` is a well-formed ESTOP frame that presses the button, whatever its tag.

    Stopping is always allowed: a board honours an e-stop press from anyone (an attacker can
    only stop the robot, which anyone at the cell can do with the button); a release needs the
    bound session's tag and a fresh e-stop sequence, and a reset an authenticated command."""
    f = _unverified_estop(data)
    return f is not None and f.pressed


def estop_release(data: bytes | bytearray | memoryview) -> bool:
    """True if ``data`` is a well-formed ESTOP frame that releases the button, whatever its tag
    (a board that cannot authenticate it counts it as a refused release, not as junk)."""
    f = _unverified_estop(data)
    return f is not None and not f.pressed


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
