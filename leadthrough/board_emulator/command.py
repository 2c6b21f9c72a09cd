"""``leadthrough board-emulator``: its options and how they run the emulator (light imports: the FMU
loads on run)."""

from __future__ import annotations

import argparse
import signal
import types
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``board-emulator`` options."""
    p.add_argument("--listen", default=None, help="UDP HOST:PORT to bind (default: the deploy file's board.address)")
    p.add_argument("--deploy", default=None, help="deploy YAML: robot file, mode, board address (default: single-host)")
    m = p.add_mutually_exclusive_group()
    m.add_argument("--lockstep", dest="lockstep", action="store_true", default=None, help="one cycle per command")
    m.add_argument("--realtime", dest="lockstep", action="store_false", help="1 kHz on the wall clock")
    p.add_argument(
        "--key-file",
        default=None,
        help="the board's pre-shared key (default: the deploy's board.key_file; made if missing)",
    )
    p.add_argument("--seed", type=int, default=0, help="FMU force-sensor noise seed")
    p.add_argument("--q0", default=None, help="start pose Q1,Q2 [rad] (default: robot.START_POSE)")
    p.add_argument("--lockstep-timeout", type=float, default=None, help="s of wall time (default: lockstep_wait + 0.5)")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this much board time [s]; 0 = never")
    p.add_argument("--quiet", action="store_true", help="no status lines on stderr")


def run_cli(args: argparse.Namespace) -> int:
    """Run the emulator from parsed ``board-emulator`` arguments."""
    from leadthrough.board_emulator.emulator import BoardEmulator
    from services.common.config import ConfigError
    from services.common.deploy import DEFAULT_DEPLOY, load_deploy
    from services.common.robot import START_POSE, load_robot
    from services.plant.board_link import BoardKeyError, board_key, parse_address
    from services.runtime import shutdown
    from services.runtime.shutdown import Shutdown
    from services.runtime.stdio import line_atomic_stderr

    deploy = load_deploy(args.deploy or DEFAULT_DEPLOY)
    d = deploy.deploy
    try:
        listen = parse_address(args.listen or (d.board.address if d.board else "127.0.0.1:47210"))
        q0 = START_POSE
        if args.q0:
            a, b = (float(x) for x in args.q0.split(","))
            q0 = (a, b)
    except ValueError as exc:
        raise ConfigError(f"board-emulator: {exc}") from exc
    lockstep = d.mode == "lockstep" if args.lockstep is None else bool(args.lockstep)
    if not lockstep:  # it stands in for the board's microcontroller, which no program on the PC delays
        from services.runtime.process import set_priority

        set_priority("board-emulator", d.priority_of("plant"))
    timeout = args.lockstep_timeout if args.lockstep_timeout is not None else d.timeouts.lockstep_wait + 0.5

    key_path = Path(args.key_file).resolve() if args.key_file else deploy.board_key_path
    try:
        psk = board_key(key_path, create=True)
    except BoardKeyError as exc:
        raise ConfigError(f"board-emulator: {exc}") from exc
    emu = BoardEmulator(
        load_robot(deploy.robot_path),
        listen,
        psk=psk,
        lockstep=lockstep,
        seed=args.seed,
        q0=q0,
        lockstep_timeout=timeout,
        quiet=args.quiet,
    )
    line_atomic_stderr()  # started by the launcher beside the services: one write per line
    shutdown.install()

    def _estop(signum: int, frame: types.FrameType | None) -> None:
        emu.pending_estop = signum == signal.SIGUSR1

    signal.signal(signal.SIGUSR1, _estop)
    signal.signal(signal.SIGUSR2, _estop)
    try:
        emu.run(args.duration)
    except Shutdown:
        pass
    finally:
        emu.close()
    return 0
