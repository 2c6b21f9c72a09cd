"""Board protocol codec, the gateway's frame receiver (hypothesis fuzz) and the calibration."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from contracts import board as P  # noqa: N812
from services.common.robot import BoardCalibration, RobotConfig
from services.plant.board_link import StateReceiver, parse_address
from services.plant.calibration import Calibration

u32 = st.integers(0, 2**32 - 1)
i32 = st.integers(-(2**31), 2**31 - 1)
i16 = st.integers(-(2**15), 2**15 - 1)
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)

states = st.builds(
    P.StateFrame,
    seq=u32,
    time_us=st.integers(0, 2**64 - 1),
    cmd_ack=u32,
    status=st.integers(0, P.STATUS_MASK),
    encoders=st.tuples(i32, i32),
    forces=st.tuples(i32, i32),
)
commands = st.builds(
    P.CommandFrame,
    seq=u32,
    ack=u32,
    flags=st.integers(0, P.CMD_MASK),
    dac=st.lists(i16, min_size=1, max_size=16).map(tuple),
)
hands = st.builds(
    P.HandFrame,
    seq=u32,
    for_state=u32,
    engaged=st.booleans(),
    anchor=st.tuples(finite, finite),
    velocity=st.tuples(finite, finite),
)
estops = st.builds(P.EstopFrame, seq=u32, pressed=st.booleans())
pairs = st.tuples(finite, finite)
truths = st.builds(P.TruthFrame, seq=u32, ee=pairs, contact_force=pairs, qd=pairs)
nonces = st.binary(min_size=16, max_size=16)
hellos = st.builds(P.HelloFrame, nonce=nonces)
welcomes = st.builds(P.WelcomeFrame, session=st.integers(1, 2**32 - 1), gw_nonce=nonces, board_nonce=nonces)
frames = st.one_of(states, commands, hands, estops, truths, hellos, welcomes)
PSK = bytes(range(32))
SID = 0x1234_5678
KEY = P.session_key(PSK, SID, b"g" * 16, b"b" * 16)


def _key_of(f: P.Frame) -> bytes:
    return PSK if isinstance(f, P.HelloFrame | P.WelcomeFrame) else KEY


def _enc(f: P.Frame) -> bytes:
    return P.encode(f, _key_of(f), 0 if isinstance(f, P.HelloFrame) else SID)


def _rx() -> StateReceiver:
    rx = StateReceiver(2)
    rx.open(SID, KEY)
    return rx


def _reseal(data: bytes, key: bytes = KEY) -> bytes:
    """Replace the tag of a frame's bytes (to reach the checks behind it)."""
    return data[:-16] + P.tag(key, data[:-16])


def test_hmac_sha256_tag_is_the_standard_one() -> None:
    # RFC 4231 test case 2: HMAC-SHA256("Jefe", "what do ya want for nothing?"), first 16 bytes
    assert P.tag(b"Jefe", b"what do ya want for nothing?").hex() == "5bdcc146bf60754e6a042426089575c7"


def test_frame_sizes() -> None:
    s = _enc(P.StateFrame(1, 1000, 0, P.ST_ENABLED, (1, 2), (3, 4)))
    assert len(s) == 60 == P.state_size(2, 2) and s[:4] == b"LT\x03\x01"
    assert len(_enc(P.CommandFrame(1, 0, P.CMD_ENABLE, (5, -5)))) == 40 == P.command_size(2)
    assert len(_enc(P.HandFrame(0, 0, True, (0.1, 0.2), (0.0, 0.0)))) == 66
    assert len(_enc(P.EstopFrame(0, True))) == 29
    assert len(_enc(P.TruthFrame(0, (0.5, 0.1), (1.0, 2.0), (0.0, 0.1)))) == 76
    assert len(_enc(P.HelloFrame(b"n" * 16))) == 40
    assert len(_enc(P.WelcomeFrame(SID, b"g" * 16, b"b" * 16))) == 56


@given(frames)
def test_round_trip(f: P.Frame) -> None:
    assert P.decode(_enc(f), _key_of(f)) == f


@given(frames)
def test_the_wrong_key_or_session_never_decodes(f: P.Frame) -> None:
    data = _enc(f)
    with pytest.raises(P.FrameError) as e:
        P.decode(data, bytes(32))
    assert e.value.reason == "auth"
    with pytest.raises(P.FrameError) as e:
        P.decode(data, None)
    assert e.value.reason == "session"


def test_session_keys_differ_per_nonce_and_session() -> None:
    a = P.session_key(PSK, SID, b"g" * 16, b"b" * 16)
    assert a != P.session_key(PSK, SID, b"g" * 16, b"c" * 16)
    assert a != P.session_key(PSK, SID + 1, b"g" * 16, b"b" * 16)
    assert a != P.session_key(bytes(32), SID, b"g" * 16, b"b" * 16)
    assert len(a) == 32 and P.new_nonce() != P.new_nonce() and P.new_session_id() != P.NO_SESSION


def test_an_estop_press_is_recognised_whatever_its_tag() -> None:
    press = P.encode_estop(P.EstopFrame(3, True), bytes(32))
    assert P.estop_press(press) and P.estop_press(press[:-16] + bytes(16))
    assert not P.estop_press(P.encode_estop(P.EstopFrame(3, False), bytes(32)))
    assert not P.estop_press(_enc(P.CommandFrame(1, 0, 0, (0, 0)))) and not P.estop_press(b"LT")


def test_an_estop_release_is_a_session_frame() -> None:
    """A release is tagged with the session key: the pre-shared key's tag, another session's
    key or number fail, and :func:`estop_release` still tells the board it was a release."""
    assert P.ESTOP not in P.PSK_TYPES
    release = P.encode_estop(P.EstopFrame(4, False), KEY, SID)
    assert P.decode(release, KEY) == P.EstopFrame(4, False)
    other = P.session_key(PSK, SID, b"g" * 16, b"c" * 16)
    for data, key in ((P.encode_estop(P.EstopFrame(4, False), PSK, SID), KEY), (release, other), (release, PSK)):
        with pytest.raises(P.FrameError) as e:
            P.decode(data, key)
        assert e.value.reason == "auth"
    assert P.estop_release(release) and P.estop_release(release[:-16] + bytes(16))
    assert not P.estop_release(P.encode_estop(P.EstopFrame(4, True), KEY, SID))
    assert not P.estop_release(release[:-1]) and not P.estop_release(_enc(P.CommandFrame(1, 0, 0, (0, 0))))
    bad_value = _reseal(release[:12] + b"\x02" + release[13:])
    assert not P.estop_release(bad_value) and not P.estop_press(bad_value)


@settings(max_examples=300)
@given(st.binary(max_size=80))
def test_random_bytes_never_crash_and_only_valid_frames_pass(data: bytes) -> None:
    rx = _rx()
    f = rx.feed(data)
    if f is None:
        assert sum(rx.rejected.values()) == 1
    else:
        assert _enc(f) == data  # accepted only if it is exactly a valid frame
    try:
        g = P.decode(data, KEY)
    except P.FrameError as exc:
        assert exc.reason in P.REASONS
    else:
        assert P.encode(g, KEY, SID) == data


@settings(max_examples=400)
@given(states, st.data())
def test_mutated_frames_are_rejected(f: P.StateFrame, data: st.DataObject) -> None:
    """Any flipped bits, any truncation or extension is rejected, never raised."""
    good = _enc(f)
    kind = data.draw(st.sampled_from(["burst", "truncate", "extend", "byte"]))
    if kind == "burst":
        start = data.draw(st.integers(0, len(good) * 8 - 1))
        width = data.draw(st.integers(1, 16))
        pattern = data.draw(st.integers(1, 2**width - 1)) | 1  # first bit of the burst flipped
        n = int.from_bytes(good, "little") ^ ((pattern << start) & ((1 << (8 * len(good))) - 1))
        bad = n.to_bytes(len(good), "little")
    elif kind == "truncate":
        bad = good[: data.draw(st.integers(0, len(good) - 1))]
    elif kind == "extend":
        bad = good + data.draw(st.binary(min_size=1, max_size=8))
    else:
        i = data.draw(st.integers(0, len(good) - 1))
        b = data.draw(st.integers(0, 255).filter(lambda v: v != good[i]))
        bad = good[:i] + bytes([b]) + good[i + 1 :]
    if bad == good:
        return
    rx = _rx()
    assert rx.feed(bad) is None
    assert sum(rx.rejected.values()) == 1
    assert rx.feed(good) == f  # the receiver is still fine


def test_rejection_reasons() -> None:
    good = _enc(P.StateFrame(7, 7000, 6, 0, (1, 2), (3, 4)))
    rx = _rx()
    assert rx.feed(good[:5]) is None and rx.rejected["length"] == 1
    assert rx.feed(b"XY" + good[2:]) is None and rx.rejected["magic"] == 1
    assert rx.feed(good[:-1] + bytes([good[-1] ^ 1])) is None and rx.rejected["auth"] == 1
    assert rx.feed(_reseal(good[:2] + b"\x01" + good[3:])) is None and rx.rejected["version"] == 1
    # version 2 ESTOP frames had the PSK's tag and no freshness: a board or gateway of it is refused
    assert P.VERSION == 3 and good[2] == 3
    assert rx.feed(_reseal(good[:2] + b"\x02" + good[3:])) is None and rx.rejected["version"] == 2
    assert rx.feed(_enc(P.CommandFrame(1, 2, 0, (0, 0)))) is None and rx.rejected["type"] == 1
    assert rx.feed(P.encode(P.StateFrame(7, 7000, 6, 0, (1, 2), (3, 4)), KEY, SID + 1)) is None
    assert rx.rejected["session"] == 1  # another session's frame
    assert rx.feed(_reseal(good[:24] + b"\x80\x00" + good[26:])) is None and rx.rejected["value"] == 1
    three = _enc(P.StateFrame(8, 8000, 6, 0, (1, 2, 3), (3, 4)))
    assert rx.feed(three) is None and rx.rejected["shape"] == 1
    assert rx.feed(_reseal(good[:26] + b"\x03" + good[27:])) is None and rx.rejected["length"] == 2
    assert rx.feed(good) is not None
    assert rx.feed(good) is None and rx.rejected["duplicate"] == 1
    assert rx.feed(_enc(P.StateFrame(6, 6000, 6, 0, (1, 2), (3, 4)))) is None and rx.rejected["out_of_order"] == 1
    assert rx.feed(_enc(P.StateFrame(10, 10000, 6, 0, (1, 2), (3, 4)))) is not None
    assert rx.lost == 2 and rx.accepted == 2
    hand = _enc(P.HandFrame(0, 0, True, (0.0, 0.0), (0.0, 0.0)))
    with pytest.raises(P.FrameError) as e:
        P.decode(_reseal(hand[:18] + struct.pack("<d", math.nan) + hand[26:]), KEY)
    assert e.value.reason == "value"
    # a receiver with no session open takes nothing
    closed = StateReceiver(2)
    assert closed.feed(good) is None and closed.rejected["session"] == 1


@given(st.lists(u32, max_size=60), u32)
def test_sequence_filter_accepts_only_newer(seqs: list[int], start: int) -> None:
    flt = P.SequenceFilter()
    accepted: list[int] = []
    for s in [start, *((start + x) % P.SEQ_MOD for x in seqs)]:
        if flt.accept(s) == "ok":
            if accepted:
                assert P.seq_diff(s, accepted[-1]) > 0
            accepted.append(s)
    assert flt.accepted == len(accepted)
    assert flt.accepted + flt.duplicate + flt.out_of_order == len(seqs) + 1


def test_sequence_wraps() -> None:
    flt = P.SequenceFilter()
    assert flt.accept(2**32 - 1) == "ok"
    assert flt.accept(0) == "ok" and flt.lost == 0
    assert flt.accept(2**32 - 1) == "out_of_order"


def test_parse_address() -> None:
    assert parse_address("127.0.0.1:47210") == ("127.0.0.1", 47210)
    for bad in ("127.0.0.1", ":1", "h:x", "h:70000"):
        with pytest.raises(ValueError):
            parse_address(bad)


# ---------------------------------------------------------------------- calibration
@given(st.tuples(st.integers(-400_000, 400_000), st.integers(-400_000, 400_000)))
def test_encoder_counts_round_trip(robot: RobotConfig, counts: tuple[int, int]) -> None:
    cal = Calibration.from_robot(robot)
    assert cal.counts_from_q(cal.q_from_counts(counts)) == counts


def test_encoder_matches_the_fmu_grid(robot: RobotConfig) -> None:
    """The FMU's quantised angle survives counts and back bit for bit (sign and offset included)."""
    cal = Calibration.from_robot(robot)
    assert robot.board is not None and robot.board.encoder_sign == [1, -1]
    for x in (0.0, 1.2, -1.9, 0.123456, 2.2):
        q = tuple(math.floor(x / qq) * qq for qq in cal.quantum)
        assert cal.q_from_counts(cal.counts_from_q(q)) == q


@given(st.tuples(st.floats(-250, 250), st.floats(-250, 250)))
def test_force_round_trip_within_quantisation(robot: RobotConfig, f: tuple[float, float]) -> None:
    cal = Calibration.from_robot(robot)
    g = cal.force_from_adc(cal.adc_from_force(f))
    tol = cal.force_quantum()
    assert abs(g[0] - f[0]) <= tol[0] + 1e-12 and abs(g[1] - f[1]) <= tol[1] + 1e-12


def test_force_saturates_beyond_the_sensor_range(robot: RobotConfig) -> None:
    cal = Calibration.from_robot(robot)
    g = cal.force_from_adc(cal.adc_from_force((1e6, -1e6)))
    assert abs(g[0]) > robot.force_sensor.range and abs(g[1]) > robot.force_sensor.range
    assert cal.adc_from_force((math.nan, 0.0)) == (cal.adc_max, cal.adc_max)


@given(st.tuples(st.floats(-60, 60), st.floats(-30, 30)))
def test_torque_round_trip_within_half_a_count(robot: RobotConfig, t: tuple[float, float]) -> None:
    cal = Calibration.from_robot(robot)
    back = cal.torque_from_dac(cal.dac_from_torque(t))
    for a, b, s in zip(back, t, cal.dac_scale, strict=True):
        assert abs(a - b) <= s / 2 + 1e-12


def test_torque_saturates_and_ignores_non_finite(robot: RobotConfig) -> None:
    cal = Calibration.from_robot(robot)
    assert cal.dac_from_torque((1e9, -1e9)) == (32767, -32767)
    assert cal.dac_from_torque((math.inf, math.nan)) == (0, 0)


def test_calibration_validation(robot: RobotConfig) -> None:
    assert robot.board is not None
    good = robot.board.model_dump()
    with pytest.raises(ValidationError, match="one entry per joint"):
        BoardCalibration.model_validate({**good, "dac_scale": [0.001]})
    with pytest.raises(ValidationError, match="invertible"):
        BoardCalibration.model_validate({**good, "force_matrix": [[1.0, 2.0], [2.0, 4.0]]})
    three = {**good, "encoder_sign": [1, 1, 1], "encoder_offset_counts": [0, 0, 0], "dac_scale": [1.0, 1.0, 1.0]}
    with pytest.raises(ValidationError, match="board calibration has 3 joints"):
        RobotConfig.model_validate({**robot.model_dump(), "board": three})
    no_board = RobotConfig.model_validate({**robot.model_dump(), "board": None})
    assert Calibration.from_robot(no_board).dac_scale[0] == pytest.approx(60.0 / 32767)
