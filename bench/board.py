"""Board link costs: frame encode/decode, and the plant's servo round trip through the gateway's
link + the emulator (lockstep, real UDP on 127.0.0.1, separate process) beside the FMU plant's
in-process step.

Prints median and p99 [us] and writes them into docs/benchmarks.md. Run: ``python -m bench.board``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

from bench._readme import percentiles_us, time_calls, update_readme
from contracts import board as P  # noqa: N812
from leadthrough.board_emulator.emulator import running_emulator
from services.common.deploy import DEFAULT_DEPLOY
from services.common.robot import START_POSE, load_robot
from services.plant.board_link import BoardClient, StateReceiver, board_key
from services.plant.calibration import Calibration
from services.plant.fmu import FmuPlant
from services.plant.interface import HandInput
from services.plant.watchdog import Actuation


def main() -> None:
    """Measure and report."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("-n", type=int, default=20000, help="calls per codec measurement")
    ap.add_argument("--cycles", type=int, default=5000, help="servo cycles per round-trip measurement")
    ap.add_argument("--no-readme", action="store_true", help="print only")
    args = ap.parse_args()
    robot = load_robot()
    cal = Calibration.from_robot(robot)
    rows: list[tuple[str, list[float]]] = []

    sid, key = 7, P.session_key(bytes(32), 7, bytes(16), bytes(16))
    state = P.StateFrame(123, 123000, 122, P.ST_ENABLED | P.ST_ENABLING, (14933, -160650), (3063, 1250))
    raw_state = P.encode_state(state, key, sid)
    cmd = P.CommandFrame(77, 123, P.CMD_ENABLE, (1500, -700))
    raw_cmd = P.encode_command(cmd, key, sid)
    rows.append(("encode state frame", time_calls(lambda k: P.encode_state(state, key, sid), args.n)))
    rows.append(("decode state frame", time_calls(lambda k: P.decode_state(raw_state, key), args.n)))
    rows.append(("encode command frame", time_calls(lambda k: P.encode_command(cmd, key, sid), args.n)))
    rows.append(("decode command frame", time_calls(lambda k: P.decode(raw_cmd, key), args.n)))
    frames = [P.encode_state(P.StateFrame(k, k * 1000, k, 0, (k, -k), (3, 4)), key, sid) for k in range(args.n)]
    rx = StateReceiver(2)
    rx.open(sid, key)

    def gateway_in(k: int) -> object:
        f = rx.feed(frames[k])
        assert f is not None
        return cal.q_from_counts(f.encoders), cal.force_from_adc(f.forces)

    rows.append(("gateway: frame -> checks -> SI (q, F)", time_calls(gateway_in, args.n)))
    torque = (12.3, -4.5)
    rows.append(
        (
            "gateway: torque -> DAC -> command frame",
            time_calls(
                lambda k: P.encode_command(P.CommandFrame(k, k, P.CMD_ENABLE, cal.dac_from_torque(torque)), key, sid),
                args.n,
            ),
        )
    )

    # ---------------------------------------------------------------- servo round trips
    act = Actuation((1.0, -0.5), True, False)
    hand = HandInput((0.45, 0.25), (0.0, 0.0), True)
    fmu = FmuPlant(robot, 0.001, q0=START_POSE)
    try:
        rows.append(("FMU plant: step (in process)", time_calls(lambda k: fmu.step(act, hand), args.cycles)))
    finally:
        fmu.close()
    with (
        tempfile.TemporaryDirectory() as tmp,
        running_emulator(DEFAULT_DEPLOY, lockstep=True, key_file=Path(tmp) / "board.key") as emu,
    ):
        c = BoardClient(emu.address, 2, board_key(Path(tmp) / "board.key", create=True))
        try:
            while c.session is None:
                c.hello()
                c.receive(0.2)
            c.send_command(P.NO_ACK, (0, 0), False, True)
            last = c.receive(5.0)
            assert last is not None
            cur = [last]

            def board_step(k: int) -> object:
                f = cur[0]
                c.send_hand(f.seq, True, hand.anchor, hand.velocity)
                seq = c.send_command(f.seq, cal.dac_from_torque(act.torque), True, False)
                g = c.receive(1.0)
                assert g is not None and g.cmd_ack == seq
                cur[0] = g
                return cal.q_from_counts(g.encoders), cal.force_from_adc(g.forces)

            time_calls(board_step, 200)  # warm up
            rows.append(("board plant: gateway link + emulator, lockstep UDP", time_calls(board_step, args.cycles)))
        finally:
            c.close()

    lines = ["| what | median [µs] | p99 [µs] |", "| --- | ---: | ---: |"]
    for name, samples in rows:
        med, p99 = percentiles_us(samples)
        lines.append(f"| {name} | {med:.2f} | {p99:.2f} |")
        print(f"{name:55s} median {med:8.2f} us   p99 {p99:8.2f} us")
    body = "\n".join(lines) + (
        f"\n\nCodec rows: {args.n} calls each (struct + HMAC-SHA256 tag, protocol v2). Round trips: {args.cycles} "
        "plant "
        "cycles; the board row is what `BoardPlant.step` does per cycle in lockstep (torque -> DAC, HAND and "
        "COMMAND datagrams, wait for the emulator's state frame, counts -> SI), with the emulator in its "
        "own process stepping the same FMU; the FMU row is the FMU plant's step in the plant process. "
        f"Load average during the run: {os.getloadavg()[0]:.1f} (other work on the machine inflates p99)."
    )
    if not args.no_readme:
        update_readme("board", body)


if __name__ == "__main__":
    main()
