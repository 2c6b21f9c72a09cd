"""leadthrough: hand-guiding controller with fuzzy workspace-boundary warnings (one subcommand per job)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NoReturn

Handler = Callable[[argparse.Namespace], int]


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
    from leadthrough.board_emulator.__main__ import run_cli

    return run_cli(args)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with all subcommands."""
    from services.runtime.options import int_in, seed

    p = _Parser(prog="leadthrough", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    c = sub.add_parser("contracts", help="message contracts: export JSON Schemas")
    csub = c.add_subparsers(dest="contracts_command", required=True, metavar="ACTION")
    ce = csub.add_parser("export", help="write one JSON Schema per message into DIR")
    ce.add_argument("dir", help="output folder")
    ce.set_defaults(func=_contracts_export)

    from services.runtime.options import duration, speed_factor

    g = sub.add_parser("guide", help="scripted hand-guiding run of the four cores (no Zenoh, no FMU)")
    g.add_argument("--seconds", type=duration, default=4.0, help="simulated time [s]")
    g.add_argument("--supervisor", choices=["on", "off"], default="on")
    g.set_defaults(func=_guide)

    from services.common.deploy import DEFAULT_DEPLOY
    from services.runtime.options import add_service_arguments

    u = sub.add_parser("up", help="start a host's router and services; restart crashed ones; stop on Ctrl-C")
    u.add_argument("deploy", nargs="?", default=str(DEFAULT_DEPLOY), help="deploy YAML (default: single-host)")
    u.add_argument("--host", action="append", help="host(s) of the deploy file to run (default: all)")
    add_service_arguments(u)
    u.set_defaults(func=_up)

    st = sub.add_parser("status", help="the live services of a deploy and their loop statistics")
    st.add_argument("deploy", nargs="?", default=str(DEFAULT_DEPLOY))
    st.add_argument("--host", default=None, help="host whose router to ask (default: the first)")
    st.add_argument("--watch", type=float, default=0.0, metavar="S", help="refresh every S seconds until Ctrl-C")
    st.set_defaults(func=_status)

    r = sub.add_parser("router", help="run one host's Zenoh router")
    r.add_argument("deploy", nargs="?", default=str(DEFAULT_DEPLOY))
    r.add_argument("--host", required=True)
    r.set_defaults(func=_router)

    ce = sub.add_parser(
        "certs", help="an offline CA and one folder per host with the mTLS certificates of its router and services"
    )
    ce.add_argument("deploy", help="deploy YAML")
    ce.add_argument("--out", default=None, help="certs folder, one subfolder per host (default: security.certs)")
    ce.add_argument("--ca", default=None, help="CA folder, kept offline (default: the certs folder's name + '-ca')")
    ce.add_argument("--days", type=int_in(1, 90), default=90, help="validity of the certificates [days], at most 90")
    ce.add_argument(
        "--renew", action="store_true", help="new keys and certificates for every identity; deny the old serials"
    )
    ce.add_argument("--new-ca", action="store_true", help="a new CA first: every older certificate stops working")
    ce.add_argument(
        "--revoke", action="append", default=[], metavar="SERIAL", help="put a serial (hex) on the deny list"
    )
    ce.set_defaults(func=_certs)

    dp = sub.add_parser("deploy", help="install a deploy file on real hosts")
    dsub = dp.add_subparsers(dest="deploy_command", required=True, metavar="ACTION")
    ds = dsub.add_parser("systemd", help="write systemd units (router, services, target) for one host")
    ds.add_argument("deploy", help="deploy YAML")
    ds.add_argument("--host", required=True, help="the host of the deploy file")
    ds.add_argument("--out", default="out/systemd", help="folder for the units (copy them to /etc/systemd/system)")
    ds.add_argument(
        "--user", default=None, help="run every unit as this user (default: a transient user per unit, DynamicUser=)"
    )
    ds.add_argument("--analyze", action="store_true", help="print each unit's systemd-analyze security exposure")
    ds.set_defaults(func=_deploy_systemd)

    from leadthrough.board_emulator.__main__ import add_arguments as add_board_emulator_arguments

    be = sub.add_parser("board-emulator", help="the robot's board, emulated on the ScaraPlant FMU (UDP)")
    add_board_emulator_arguments(be)
    be.set_defaults(func=_board_emulator)

    d = sub.add_parser("demo", help="the main job (what `make demo` runs): experiments 1-4, teach -> replay, report")
    d.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    d.add_argument("--deploy", default=None, help="deploy YAML (default: single-host)")
    d.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep")
    d.set_defaults(func=_demo)

    def _run_flags(a: argparse.ArgumentParser) -> None:
        a.add_argument("--mode", choices=["lockstep", "realtime"], default=None, help="override the deploy's mode")
        a.add_argument("--deploy", default=None, help="deploy YAML (default: single-host)")
        a.add_argument("--isolate", action="store_true", help="use free router ports (beside other runs)")
        a.add_argument("--verbose", action="store_true", help="services log to the terminal, not to a file")
        a.add_argument("--no-report", action="store_true", help="do not draw the report figures (RUN/index.md)")

    ex = sub.add_parser("experiment", help="run one of the paper's experiments; write DIR/summary.json and the MCAP")
    ex.add_argument(
        "name", choices=["position_tracking", "singularity", "joint_limit", "stubborn_operator", "stubborn_hard"]
    )
    ex.add_argument("--out", required=True, help="output folder")
    ex.add_argument("--supervisor", choices=["on", "off"], default="on", help="off: the conventional baseline")
    ex.add_argument(
        "--plant",
        choices=["fmu", "board"],
        default=None,
        help="board: the board gateway against the emulator it starts",
    )
    ex.add_argument(
        "--max-force",
        type=_force,
        default=None,
        metavar="N",
        help="the simulated operator pushes at most N newtons (default: the scenario's)",
    )
    _run_flags(ex)
    ex.set_defaults(func=_experiment)

    sy = sub.add_parser(
        "study", help="Monte Carlo over simulated operators: crossing rates of the strategies (in process, no Zenoh)"
    )
    sy.add_argument(
        "--n", type=int_in(1, 10_000_000), required=True, help="number of operators (each runs every strategy)"
    )
    sy.add_argument("--out", required=True, help="output folder: results.json, runs.jsonl, figures")
    sy.add_argument(
        "--strategies",
        nargs="+",
        choices=["baseline", "paper", "predictive", "repulsive"],
        default=None,
        help="strategies to compare (default: all four)",
    )
    sy.add_argument("--workers", type=int_in(1, 10_000_000), default=1, help="processes of a local pool (default 1)")
    sy.add_argument("--seed", type=seed, default=0, help="study seed: the same seed draws the same operators")
    sy.add_argument("--cluster", metavar="ADDRESS", default=None, help="a Dask distributed scheduler (tcp://HOST:PORT)")
    sy.add_argument(
        "--verify",
        type=int_in(0, 1000),
        default=0,
        metavar="K",
        help="repeat K of the runs on the distributed system (Zenoh, every service a process); exit 1 if any disagrees",
    )
    sy.set_defaults(func=_study)

    rp = sub.add_parser("report", help="figures like the paper's and index.md for a recorded run")
    rp.add_argument("mcap", help="the run's MCAP file")
    rp.add_argument("--out", required=True, help="output folder")
    rp.add_argument("--deploy", default=None, help="deploy YAML the run used (robot, gains)")
    rp.add_argument("--title", default=None)
    rp.add_argument("--summary", default=None, help="JSON file of figures of merit to tabulate")
    rp.add_argument("--reference", default=None, help="the taught run (for a replay's path figure)")
    rp.set_defaults(func=_report)

    te = sub.add_parser("teach", help="record a taught path while the (simulated) operator guides the arm")
    te.add_argument("--out", required=True, help="MCAP file to write")
    te.add_argument("--scenario", default="teach", help="operator scenario (name or YAML path)")
    _run_flags(te)
    te.set_defaults(func=_teach)

    rl = sub.add_parser("replay", help="play a taught path back through the position controller alone")
    rl.add_argument("path", help="the taught run's MCAP (from `leadthrough teach`)")
    rl.add_argument("--speed", type=speed_factor, default=1.0, help="playback speed factor in (0, 100]")
    rl.add_argument("--out", default=None, help="MCAP of the replay (default: PATH-replay.mcap)")
    rl.add_argument("--summary", default=None, help="merge the replay section into this summary.json")
    _run_flags(rl)
    rl.set_defaults(func=_replay)

    pe = sub.add_parser("pendant", help="the web teach pendant of a running system (http://127.0.0.1:8080/)")
    pe.add_argument("deploy", help="deploy YAML of the running system")
    pe.add_argument("--port", type=_port, default=8080, help="HTTP port (default 8080)")
    pe.add_argument("--bind", default="127.0.0.1", help="address to listen on (default: this machine only)")
    pe.add_argument("--host", default=None, help="deploy host whose router to join (default: the recorder's)")
    pe.add_argument("--work", default="out/pendant", help="folder for replay trajectories and the replay log")
    pe.add_argument(
        "--taught",
        default="out/runs/taught",
        help="the recorder's folder of taught paths, the 'taught' folder beside `up --record` "
        "(default out/runs/taught); only files in it are replayed",
    )
    pe.add_argument(
        "--token-role",
        choices=["viewer", "operator", "engineer"],
        default="engineer",
        help="role the printed sign-in URL gives (default engineer: whoever started the pendant)",
    )
    pe.add_argument("--users", default=None, help="password file of accounts (leadthrough pendant-user)")
    pe.add_argument("--no-token", action="store_true", help="no sign-in token: accounts of --users only")
    pe.set_defaults(func=_pendant)

    pu = sub.add_parser("pendant-user", help="add or change an account of a pendant password file")
    pu.add_argument("file", help="password file (made 0600 if new)")
    pu.add_argument("name", help="user name")
    pu.add_argument("--role", choices=["viewer", "operator", "engineer"], required=True)
    pu.add_argument("--password-stdin", action="store_true", help="read the password from standard input")
    pu.set_defaults(func=_pendant_user)

    fx = sub.add_parser("foxglove", help="a Foxglove live bridge of a running system (ws://127.0.0.1:8765)")
    fx.add_argument("deploy", help="deploy YAML of the running system")
    fx.add_argument("--port", type=_port, default=8765, help="WebSocket port (default 8765)")
    fx.add_argument("--bind", default="127.0.0.1", help="address to listen on (default: this machine only)")
    fx.add_argument("--host", default=None, help="deploy host whose router to join (default: the first)")
    fx.set_defaults(func=_foxglove)

    f = sub.add_parser("fmu", help="the ScaraPlant FMU")
    fsub = f.add_subparsers(dest="fmu_command", required=True, metavar="ACTION")
    fb = fsub.add_parser("build", help="build build/ScaraPlant.fmu from plant_fmu/ (only when sources changed)")
    fb.add_argument("--force", action="store_true", help="rebuild even if up to date")
    fb.set_defaults(func=_fmu_build)

    s = sub.add_parser("check-stability", help="python-control margins of the chosen gains; exit 1 on failure")
    s.add_argument("--gains", help="gains YAML (default: the deploy file's)")
    s.add_argument("--robot", help="robot YAML (default: the deploy file's)")
    s.add_argument("--deploy", default=None, help="deploy YAML (default: deploy/single-host.yaml)")
    s.add_argument("--requirements", help="required margins and operator arm (default: deploy/requirements.yaml)")
    s.add_argument("--json", action="store_true", help="print JSON instead of a table")
    s.add_argument("--plots", metavar="DIR", help="write Bode/Nyquist PNGs into DIR")
    s.set_defaults(func=_check_stability)

    lim = sub.add_parser(
        "check-limits", help="the safety margins derived from the robot and gains; exit 1 if none fits"
    )
    lim.add_argument("--gains", help="gains YAML (default: the deploy file's)")
    lim.add_argument("--robot", help="robot YAML (default: the deploy file's)")
    lim.add_argument("--deploy", default=None, help="deploy YAML (default: deploy/single-host.yaml)")
    lim.add_argument("--json", action="store_true", help="print JSON instead of a table")
    lim.set_defaults(func=_check_limits)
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
