"""leadthrough: hand-guiding controller with fuzzy workspace-boundary warnings (one subcommand per job)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn

Handler = Callable[[argparse.Namespace], int]


@dataclass(frozen=True)
class _Command:
    """One subcommand: its name, the function that adds its arguments, the handler it runs (None:
    a group whose actions name their own), and its one-line help."""

    name: str
    arguments: Callable[[argparse.ArgumentParser], None]
    run: Handler | None
    help: str


class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line (and exit 2)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def _contracts_export(args: argparse.Namespace) -> int:
    from contracts.schemas_export import export_schemas

    for path in export_schemas(args.dir):
        print(path)
    return 0


def _guide(args: argparse.Namespace) -> int:
    from leadthrough.scripted import run_guide

    return run_guide(seconds=args.seconds, supervisor=args.supervisor == "on")


def _demo(args: argparse.Namespace) -> int:
    from leadthrough.experiments.demo import cli

    return cli(args)


def _figures(args: argparse.Namespace, code: int) -> int:
    """After ``experiment``, ``teach`` or ``replay``: the run's report figures, unless --no-report
    (the command leaves ``args.figures`` = (mcap, title, metrics, supervised, reference))."""
    what = getattr(args, "figures", None)
    if what is None:
        return code
    from leadthrough.report.build import write_figures
    from services.common.deploy import DEFAULT_DEPLOY

    mcap, title, metrics, supervised, reference = what
    write_figures(mcap, args.deploy or DEFAULT_DEPLOY, title, metrics, supervised, reference)
    return code


def _force(text: str) -> float:
    """A push [N] for ``--max-force``: finite and in (0, 1000]."""
    try:
        f = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0.0 < f <= 1000.0:
        raise argparse.ArgumentTypeError(f"{text} N: give a force in (0, 1000] N")
    return f


def _experiment(args: argparse.Namespace) -> int:
    from leadthrough.experiments.harness import cli

    return _figures(args, cli(args))


def _study(args: argparse.Namespace) -> int:
    from leadthrough.study.runner import cli

    return cli(args)


def _report(args: argparse.Namespace) -> int:
    from leadthrough.report.build import cli

    return cli(args)


def _teach(args: argparse.Namespace) -> int:
    from leadthrough.experiments.teach import teach_cli

    return _figures(args, teach_cli(args))


def _replay(args: argparse.Namespace) -> int:
    from leadthrough.experiments.teach import replay_cli

    return _figures(args, replay_cli(args))


def _pendant(args: argparse.Namespace) -> int:
    from leadthrough.pendant.server import serve

    return serve(
        args.deploy,
        args.host,
        args.bind,
        args.port,
        Path(args.work),
        taught=Path(args.taught),
        token_role=args.token_role,
        users_file=Path(args.users) if args.users else None,
        token=not args.no_token,
    )


def _pendant_user(args: argparse.Namespace) -> int:
    import getpass

    from leadthrough.pendant.auth import write_user

    if args.password_stdin:
        password = sys.stdin.readline().rstrip("\n")
    else:
        password = getpass.getpass(f"password for {args.name}: ")
        if getpass.getpass("again: ") != password:
            print("pendant-user: the passwords differ", file=sys.stderr)
            return 2
    if len(password) < 8:
        print("pendant-user: a password needs at least 8 characters", file=sys.stderr)
        return 2
    try:
        write_user(Path(args.file), args.name, args.role, password)
    except (OSError, ValueError) as exc:
        print(f"pendant-user: {exc}", file=sys.stderr)
        return 2
    print(f"pendant-user: {args.name} ({args.role}) in {args.file}", file=sys.stderr)
    return 0


def _foxglove(args: argparse.Namespace) -> int:
    from leadthrough.pendant.foxglove_bridge import serve

    return serve(args.deploy, args.host, args.bind, args.port)


def _port(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 < v < 65536:
        raise argparse.ArgumentTypeError(f"must be in 1..65535, got {text}")
    return v


def _fmu_build(args: argparse.Namespace) -> int:
    from plant_fmu.build import build_fmu

    print(build_fmu(force=args.force))
    return 0


def _check_stability(args: argparse.Namespace) -> int:
    from leadthrough.stability.cli import run

    return run(args)


def _check_limits(args: argparse.Namespace) -> int:
    from leadthrough.stability.limits_cli import run

    return run(args)


def _up(args: argparse.Namespace) -> int:
    from services.common import security
    from services.common.deploy import load_deploy
    from services.launcher import up
    from services.runtime.options import service_options

    deploy = load_deploy(args.deploy)
    sec = deploy.deploy.security
    keys = [] if sec.insecure_no_tls or sec.create else security.readable_ca_keys(deploy.certs_dir)
    if keys:  # an offline CA: whoever reads its key mints any identity (security.create only warns)
        print(
            f"leadthrough up: {deploy.path}: security.certs: the CA key {keys[0]} is readable here: "
            "keep the CA folder offline (hosts need ca.pem and their own folder only)",
            file=sys.stderr,
        )
        return 1
    return up(args.deploy, args.host or None, service_options(args))


def _status(args: argparse.Namespace) -> int:
    from services.launcher import status

    return status(args.deploy, args.host, args.watch)


def _router(args: argparse.Namespace) -> int:
    from services.runtime.process import run_router

    return run_router(args.deploy, args.host)


def _certs(args: argparse.Namespace) -> int:
    from services.common import security
    from services.common.config import ConfigError
    from services.common.deploy import load_deploy
    from services.common.robot import load_robot

    deploy = load_deploy(args.deploy)
    out = Path(args.out) if args.out else deploy.certs_dir
    ca = Path(args.ca) if args.ca else security.ca_dir_of(out)
    try:
        if args.revoke:
            for line in security.revoke(ca, [security.parse_serial(x) for x in args.revoke]):
                print(f"certs: denied {line}", file=sys.stderr)
        hosts = security.plan(deploy.deploy.hosts)
        files = security.make_certs(
            out,
            load_robot(deploy.robot_path).name,
            hosts,
            ca_dir=ca,
            days=args.days,
            renew=args.renew,
            new_ca=args.new_ca,
        )
    except ValueError as exc:
        raise ConfigError(f"certs: {exc}") from None
    for p in files:
        print(p)
    print(
        f"certs: CA in {ca} (keep it offline); one folder per host in {out} ({', '.join(hosts)}): copy each "
        "host its own folder, nothing else",
        file=sys.stderr,
    )
    return 0


def _deploy_systemd(args: argparse.Namespace) -> int:
    from leadthrough.systemd import closed_to_others, write_units
    from services.common.deploy import load_deploy

    deploy = load_deploy(args.deploy)
    written = write_units(deploy, args.host, Path(args.out), user=args.user)
    for p in written:
        print(p)
    closed = closed_to_others([Path(sys.executable).resolve(), Path(__file__).resolve(), deploy.path])
    if closed is not None and args.user is None:
        print(
            f"WARNING deploy systemd: {closed} is closed to other users, and the interpreter, the code or the "
            "deploy file lies behind it: the units' transient users cannot start them; install them under "
            "/opt or /usr, or give --user",
            file=sys.stderr,
        )
    if args.analyze:
        from leadthrough.systemd import exposure

        try:
            for name, score in sorted(exposure(p for p in written if p.suffix == ".service").items()):
                print(f"{name}: exposure {score:.1f} (systemd-analyze security; <= 3.9 is OK)")
        except RuntimeError as exc:
            print(f"deploy systemd: --analyze: {exc}", file=sys.stderr)
            return 1
    return 0


def _board_emulator(args: argparse.Namespace) -> int:
    from leadthrough.board_emulator.command import run_cli

    return run_cli(args)


def _subcommands(p: argparse.ArgumentParser, dest: str, metavar: str, table: Sequence[_Command]) -> None:
    """Add one subparser of ``p`` per entry of ``table`` (the chosen name lands in ``args.<dest>``)."""
    sub = p.add_subparsers(dest=dest, required=True, metavar=metavar)
    for cmd in table:
        a = sub.add_parser(cmd.name, help=cmd.help)
        cmd.arguments(a)
        if cmd.run is not None:
            a.set_defaults(func=cmd.run)


def _actions(dest: str, *table: _Command) -> Callable[[argparse.ArgumentParser], None]:
    """The arguments of a command group: one action (a subcommand) per entry of ``table``."""

    def arguments(a: argparse.ArgumentParser) -> None:
        _subcommands(a, dest, "ACTION", table)

    return arguments


def _contracts_export_arguments(a: argparse.ArgumentParser) -> None:
    a.add_argument("dir", help="output folder")


def _guide_arguments(a: argparse.ArgumentParser) -> None:
    from services.runtime.options import duration

    a.add_argument("--seconds", type=duration, default=4.0, help="simulated time [s]")
    a.add_argument("--supervisor", choices=["on", "off"], default="on")


def _up_arguments(a: argparse.ArgumentParser) -> None:
    from services.common.deploy import DEFAULT_DEPLOY
    from services.runtime.options import add_service_arguments

    a.add_argument("deploy", nargs="?", default=str(DEFAULT_DEPLOY), help="deploy YAML (default: single-host)")
    a.add_argument("--host", action="append", help="host(s) of the deploy file to run (default: all)")
    add_service_arguments(a)


def _status_arguments(a: argparse.ArgumentParser) -> None:
    from services.common.deploy import DEFAULT_DEPLOY

    a.add_argument("deploy", nargs="?", default=str(DEFAULT_DEPLOY))
    a.add_argument("--host", default=None, help="host whose router to ask (default: the first)")
    a.add_argument("--watch", type=float, default=0.0, metavar="S", help="refresh every S seconds until Ctrl-C")


def _router_arguments(a: argparse.ArgumentParser) -> None:
    from services.common.deploy import DEFAULT_DEPLOY

    a.add_argument("deploy", nargs="?", default=str(DEFAULT_DEPLOY))
    a.add_argument("--host", required=True)


def _certs_arguments(a: argparse.ArgumentParser) -> None:
    from services.runtime.options import int_in

    a.add_argument("deploy", help="deploy YAML")
    a.add_argument("--out", default=None, help="certs folder, one subfolder per host (default: security.certs)")
    a.add_argument("--ca", default=None, help="CA folder, kept offline (default: the certs folder's name + '-ca')")
    a.add_argument("--days", type=int_in(1, 90), default=90, help="validity of the certificates [days], at most 90")
    a.add_argument(
        "--renew", action="store_true", help="new keys and certificates for every identity; deny the old serials"
    )
    a.add_argument("--new-ca", action="store_true", help="a new CA first: every older certificate stops working")
    a.add_argument(
        "--revoke", action="append", default=[], metavar="SERIAL", help="put a serial (hex) on the deny list"
    )


def _deploy_systemd_arguments(a: argparse.ArgumentParser) -> None:
    a.add_argument("deploy", help="deploy YAML")
    a.add_argument("--host", required=True, help="the host of the deploy file")
    a.add_argument("--out", default="out/systemd", help="folder for the units (copy them to /etc/systemd/system)")
    a.add_argument(
        "--user", default=None, help="run every unit as this user (default: a transient user per unit, DynamicUser=)"
    )
    a.add_argument("--analyze", action="store_true", help="print each unit's systemd-analyze security exposure")


def _board_emulator_arguments(a: argparse.ArgumentParser) -> None:
    from leadthrough.board_emulator.command import add_arguments

    add_arguments(a)


def _demo_arguments(a: argparse.ArgumentParser) -> None:
    a.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    a.add_argument("--deploy", default=None, help="deploy YAML (default: single-host)")
    a.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep")


def _run_flags(a: argparse.ArgumentParser) -> None:
    """The options of a run on the distributed system (``experiment``, ``teach``, ``replay``)."""
    a.add_argument("--mode", choices=["lockstep", "realtime"], default=None, help="override the deploy's mode")
    a.add_argument("--deploy", default=None, help="deploy YAML (default: single-host)")
    a.add_argument("--isolate", action="store_true", help="use free router ports (beside other runs)")
    a.add_argument("--verbose", action="store_true", help="services log to the terminal, not to a file")
    a.add_argument("--no-report", action="store_true", help="do not draw the report figures (RUN/index.md)")


def _experiment_arguments(a: argparse.ArgumentParser) -> None:
    a.add_argument(
        "name", choices=["position_tracking", "singularity", "joint_limit", "stubborn_operator", "stubborn_hard"]
    )
    a.add_argument("--out", required=True, help="output folder")
    a.add_argument("--supervisor", choices=["on", "off"], default="on", help="off: the conventional baseline")
    a.add_argument(
        "--plant",
        choices=["fmu", "board"],
        default=None,
        help="board: the board gateway against the emulator it starts",
    )
    a.add_argument(
        "--max-force",
        type=_force,
        default=None,
        metavar="N",
        help="the simulated operator pushes at most N newtons (default: the scenario's)",
    )
    _run_flags(a)


def _study_arguments(a: argparse.ArgumentParser) -> None:
    from leadthrough.study.strategies import STRATEGIES
    from services.runtime.options import int_in, seed

    a.add_argument(
        "--n",
        type=int_in(1, 10_000_000),
        required=True,
        help="push operators in the main set (each runs every strategy); the other task sets are sized from it",
    )
    a.add_argument("--out", required=True, help="output folder: results.json, runs.jsonl, report.md, figures")
    a.add_argument(
        "--strategies",
        nargs="+",
        choices=list(STRATEGIES),
        default=None,
        metavar="STRATEGY",
        help=f"strategies to compare, of {', '.join(STRATEGIES)} (default: all {len(STRATEGIES)})",
    )
    a.add_argument(
        "--no-extra",
        action="store_true",
        help="the main push operators only: no near-boundary tasks, held-out sets or sensitivity variants",
    )
    a.add_argument("--workers", type=int_in(1, 10_000_000), default=1, help="processes of a local pool (default 1)")
    a.add_argument("--seed", type=seed, default=0, help="study seed: the same seed draws the same operators")
    a.add_argument("--cluster", metavar="ADDRESS", default=None, help="a Dask distributed scheduler (tcp://HOST:PORT)")
    a.add_argument(
        "--verify",
        type=int_in(0, 1000),
        default=0,
        metavar="K",
        help="repeat K of the runs on the distributed system (Zenoh, every service a process); exit 1 if any disagrees",
    )


def _report_arguments(a: argparse.ArgumentParser) -> None:
    a.add_argument("mcap", help="the run's MCAP file")
    a.add_argument("--out", required=True, help="output folder")
    a.add_argument("--deploy", default=None, help="deploy YAML the run used (robot, gains)")
    a.add_argument("--title", default=None)
    a.add_argument("--summary", default=None, help="JSON file of figures of merit to tabulate")
    a.add_argument("--reference", default=None, help="the taught run (for a replay's path figure)")


def _teach_arguments(a: argparse.ArgumentParser) -> None:
    a.add_argument("--out", required=True, help="MCAP file to write")
    a.add_argument("--scenario", default="teach", help="operator scenario (name or YAML path)")
    _run_flags(a)


def _replay_arguments(a: argparse.ArgumentParser) -> None:
    from services.runtime.options import speed_factor

    a.add_argument("path", help="the taught run's MCAP (from `leadthrough teach`)")
    a.add_argument("--speed", type=speed_factor, default=1.0, help="playback speed factor in (0, 100]")
    a.add_argument("--out", default=None, help="MCAP of the replay (default: PATH-replay.mcap)")
    a.add_argument("--summary", default=None, help="merge the replay section into this summary.json")
    _run_flags(a)


def _live_flags(a: argparse.ArgumentParser, port: int, port_help: str, host_default: str) -> None:
    """The options of a server beside a running system (``pendant``, ``foxglove``): its deploy file,
    the port [1..65535] and address to listen on, the deploy host whose router it joins."""
    a.add_argument("deploy", help="deploy YAML of the running system")
    a.add_argument("--port", type=_port, default=port, help=f"{port_help} (default {port})")
    a.add_argument("--bind", default="127.0.0.1", help="address to listen on (default: this machine only)")
    a.add_argument("--host", default=None, help=f"deploy host whose router to join (default: {host_default})")


def _pendant_arguments(a: argparse.ArgumentParser) -> None:
    _live_flags(a, 8080, "HTTP port", "the recorder's")
    a.add_argument("--work", default="out/pendant", help="folder for replay trajectories and the replay log")
    a.add_argument(
        "--taught",
        default="out/runs/taught",
        help="the recorder's folder of taught paths, the 'taught' folder beside `up --record` "
        "(default out/runs/taught); only files in it are replayed",
    )
    a.add_argument(
        "--token-role",
        choices=["viewer", "operator", "engineer"],
        default="engineer",
        help="role the printed sign-in URL gives (default engineer: whoever started the pendant)",
    )
    a.add_argument("--users", default=None, help="password file of accounts (leadthrough pendant-user)")
    a.add_argument("--no-token", action="store_true", help="no sign-in token: accounts of --users only")


def _pendant_user_arguments(a: argparse.ArgumentParser) -> None:
    a.add_argument("file", help="password file (made 0600 if new)")
    a.add_argument("name", help="user name")
    a.add_argument("--role", choices=["viewer", "operator", "engineer"], required=True)
    a.add_argument("--password-stdin", action="store_true", help="read the password from standard input")


def _foxglove_arguments(a: argparse.ArgumentParser) -> None:
    _live_flags(a, 8765, "WebSocket port", "the first")


def _fmu_build_arguments(a: argparse.ArgumentParser) -> None:
    a.add_argument("--force", action="store_true", help="rebuild even if up to date")


def _model_flags(a: argparse.ArgumentParser) -> None:
    """The gains, robot and deploy files a check reads (``check-stability``, ``check-limits``)."""
    a.add_argument("--gains", help="gains YAML (default: the deploy file's)")
    a.add_argument("--robot", help="robot YAML (default: the deploy file's)")
    a.add_argument("--deploy", default=None, help="deploy YAML (default: deploy/single-host.yaml)")


def _check_stability_arguments(a: argparse.ArgumentParser) -> None:
    _model_flags(a)
    a.add_argument("--requirements", help="required margins and operator arm (default: deploy/requirements.yaml)")
    a.add_argument("--json", action="store_true", help="print JSON instead of a table")
    a.add_argument("--plots", metavar="DIR", help="write Bode/Nyquist PNGs into DIR")


def _check_limits_arguments(a: argparse.ArgumentParser) -> None:
    _model_flags(a)
    a.add_argument("--json", action="store_true", help="print JSON instead of a table")


# fmt: off
#: The actions of the command groups ``contracts``, ``deploy`` and ``fmu``.
_CONTRACTS = (
    _Command("export", _contracts_export_arguments, _contracts_export,
             "write one JSON Schema per message into DIR"),
)
_DEPLOY = (
    _Command("systemd", _deploy_systemd_arguments, _deploy_systemd,
             "write systemd units (router, services, target) for one host"),
)
_FMU = (
    _Command("build", _fmu_build_arguments, _fmu_build,
             "build build/ScaraPlant.fmu from plant_fmu/ (only when sources changed)"),
)
_contracts_actions = _actions("contracts_command", *_CONTRACTS)
_deploy_actions = _actions("deploy_command", *_DEPLOY)
_fmu_actions = _actions("fmu_command", *_FMU)

#: Every subcommand of ``leadthrough``, in the order ``--help`` lists them.
COMMANDS = (
    _Command("contracts", _contracts_actions, None,
             "message contracts: export JSON Schemas"),
    _Command("guide", _guide_arguments, _guide,
             "scripted hand-guiding run of the four cores (no Zenoh, no FMU)"),
    _Command("up", _up_arguments, _up,
             "start a host's router and services; restart crashed ones; stop on Ctrl-C"),
    _Command("status", _status_arguments, _status,
             "the live services of a deploy and their loop statistics"),
    _Command("router", _router_arguments, _router,
             "run one host's Zenoh router"),
    _Command("certs", _certs_arguments, _certs,
             "an offline CA and one folder per host with the mTLS certificates of its router and services"),
    _Command("deploy", _deploy_actions, None,
             "install a deploy file on real hosts"),
    _Command("board-emulator", _board_emulator_arguments, _board_emulator,
             "the robot's board, emulated on the ScaraPlant FMU (UDP)"),
    _Command("demo", _demo_arguments, _demo,
             "the main job (what `make demo` runs): experiments 1-4, teach -> replay, report"),
    _Command("experiment", _experiment_arguments, _experiment,
             "run one of the paper's experiments; write DIR/summary.json and the MCAP"),
    _Command("study", _study_arguments, _study,
             "Monte Carlo over simulated operators: crossing rates of the strategies (in process, no Zenoh)"),
    _Command("report", _report_arguments, _report,
             "figures like the paper's and index.md for a recorded run"),
    _Command("teach", _teach_arguments, _teach,
             "record a taught path while the (simulated) operator guides the arm"),
    _Command("replay", _replay_arguments, _replay,
             "play a taught path back through the position controller alone"),
    _Command("pendant", _pendant_arguments, _pendant,
             "the web teach pendant of a running system (http://127.0.0.1:8080/)"),
    _Command("pendant-user", _pendant_user_arguments, _pendant_user,
             "add or change an account of a pendant password file"),
    _Command("foxglove", _foxglove_arguments, _foxglove,
             "a Foxglove live bridge of a running system (ws://127.0.0.1:8765)"),
    _Command("fmu", _fmu_actions, None,
             "the ScaraPlant FMU"),
    _Command("check-stability", _check_stability_arguments, _check_stability,
             "python-control margins of the chosen gains; exit 1 on failure"),
    _Command("check-limits", _check_limits_arguments, _check_limits,
             "the safety margins derived from the robot and gains; exit 1 if none fits"),
)
# fmt: on


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with all subcommands (:data:`COMMANDS`)."""
    p = _Parser(prog="leadthrough", description=__doc__)
    _subcommands(p, "command", "COMMAND", COMMANDS)
    return p


def run_command(func: Handler, args: argparse.Namespace, prog: str) -> int:
    """``func(args)``'s exit code; a :class:`~services.common.config.ConfigError` is reported as one
    line ``prog: error`` on stderr, with exit code 2."""
    from services.common.config import ConfigError

    try:
        return func(args)
    except ConfigError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``leadthrough`` console script."""
    args = build_parser().parse_args(argv)
    func: Handler = args.func
    return run_command(func, args, "leadthrough")


if __name__ == "__main__":
    sys.exit(main())
