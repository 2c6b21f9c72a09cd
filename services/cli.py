"""``leadthrough`` command line: one subcommand per job."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

Handler = Callable[[argparse.Namespace], int]


def _contracts_export(args: argparse.Namespace) -> int:
    from contracts.schemas_export import export_schemas

    for path in export_schemas(args.dir):
        print(path)
    return 0


def _guide(args: argparse.Namespace) -> int:
    from services.scripted import run_guide

    return run_guide(seconds=args.seconds, supervisor=args.supervisor == "on")


def _demo(args: argparse.Namespace) -> int:
    from services.scripted import run_guide

    return run_guide(seconds=6.0, supervisor=True)


def _fmu_build(args: argparse.Namespace) -> int:
    from plant_fmu.build import build_fmu

    print(build_fmu(force=args.force))
    return 0


def _check_stability(args: argparse.Namespace) -> int:
    from services.stability.cli import run

    return run(args)


def _up(args: argparse.Namespace) -> int:
    from services.launcher import up
    from services.options import run_options

    return up(args.deploy, args.host or None, run_options(args))


def _status(args: argparse.Namespace) -> int:
    from services.launcher import status

    return status(args.deploy, args.host)


def _router(args: argparse.Namespace) -> int:
    from services.run import run_router

    return run_router(args.deploy, args.host)


def _board_emulator(args: argparse.Namespace) -> int:
    from services.board.cli import run_cli

    return run_cli(args)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with all subcommands."""
    p = argparse.ArgumentParser(prog="leadthrough", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    c = sub.add_parser("contracts", help="message contracts: export JSON Schemas")
    csub = c.add_subparsers(dest="contracts_command", required=True, metavar="ACTION")
    ce = csub.add_parser("export", help="write one JSON Schema per message into DIR")
    ce.add_argument("dir", help="output folder")
    ce.set_defaults(func=_contracts_export)

    g = sub.add_parser("guide", help="scripted hand-guiding run of the four cores (no Zenoh, no FMU)")
    g.add_argument("--seconds", type=float, default=4.0, help="simulated time [s]")
    g.add_argument("--supervisor", choices=["on", "off"], default="on")
    g.set_defaults(func=_guide)

    from services.common.deploy import DEFAULT_DEPLOY
    from services.options import add_run_arguments

    u = sub.add_parser("up", help="start a host's router and services; restart crashed ones; stop on Ctrl-C")
    u.add_argument("deploy", nargs="?", default=str(DEFAULT_DEPLOY), help="deploy YAML (default: single-host)")
    u.add_argument("--host", action="append", help="host(s) of the deploy file to run (default: all)")
    add_run_arguments(u)
    u.set_defaults(func=_up)

    st = sub.add_parser("status", help="list the live services of a deploy")
    st.add_argument("deploy", nargs="?", default=str(DEFAULT_DEPLOY))
    st.add_argument("--host", default=None, help="host whose router to ask (default: the first)")
    st.set_defaults(func=_status)

    r = sub.add_parser("router", help="run one host's Zenoh router")
    r.add_argument("deploy", nargs="?", default=str(DEFAULT_DEPLOY))
    r.add_argument("--host", required=True)
    r.set_defaults(func=_router)

    from services.board.cli import add_arguments as add_board_emulator_arguments

    be = sub.add_parser("board-emulator", help="the robot's board, emulated on the ScaraPlant FMU (UDP)")
    add_board_emulator_arguments(be)
    be.set_defaults(func=_board_emulator)

    d = sub.add_parser("demo", help="the main job (what `make demo` runs)")
    d.set_defaults(func=_demo)

    f = sub.add_parser("fmu", help="the ScaraPlant FMU")
    fsub = f.add_subparsers(dest="fmu_command", required=True, metavar="ACTION")
    fb = fsub.add_parser("build", help="build build/ScaraPlant.fmu from plant_fmu/ (only when sources changed)")
    fb.add_argument("--force", action="store_true", help="rebuild even if up to date")
    fb.set_defaults(func=_fmu_build)

    s = sub.add_parser("check-stability", help="python-control margins of the chosen gains; exit 1 on failure")
    s.add_argument("--gains", help="gains YAML (default: the deploy file's)")
    s.add_argument("--robot", help="robot YAML (default: the deploy file's)")
    s.add_argument("--deploy", default=None, help="deploy YAML (default: deploy/single-host.yaml)")
    s.add_argument("--json", action="store_true", help="print JSON instead of a table")
    s.add_argument("--plots", metavar="DIR", help="write Bode/Nyquist PNGs into DIR")
    s.set_defaults(func=_check_stability)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``leadthrough`` console script."""
    from services.common.config import ConfigError

    args = build_parser().parse_args(argv)
    func: Handler = args.func
    try:
        return func(args)
    except ConfigError as exc:
        print(f"leadthrough: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
