"""``leadthrough up``: start a host's router and services as child processes and keep them up.

Per host: the router first (its port must accept connections), then the services (recorder
first so it sees cycle 0; the plant waits for everyone's liveliness token anyway). With
``plant: board`` and ``board.emulator: true`` the FMU-backed board emulator is started too, on
the plant's host, before the services, unless something already listens at ``board.address``. A crashed
service is restarted after a backoff that doubles up to ``restart.backoff_max_s``, at most
``restart.max_restarts`` times; a service that keeps crashing past that stops the run safely
(the controllers first, so the plant's watchdog brakes the arm, then the plant) and ``up``
exits 1. When the plant finishes its ``--duration`` the run is over: everything is stopped and
``up`` exits 0. Ctrl-C or SIGTERM stops everything cleanly (SIGTERM to each child once,
SIGKILL after a grace period).

``up`` refuses to start, in one line and with exit 1, when a router endpoint of its hosts is
already taken (another run of the same deploy file, or another program) or the robot's
services are already live on the bus. Children run in their own session (a terminal's Ctrl-C
reaches only the launcher, which stops each child once) and die with the launcher, even when
it is SIGKILLed (:func:`services.runtime.process.die_with_parent`).
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from contracts import LoopStats
from services.common.deploy import LoadedDeploy, load_deploy
from services.runtime import shutdown
from services.runtime.liveliness import live_on
from services.runtime.node import RESTART_ENV
from services.runtime.options import ServiceOptions
from services.runtime.process import PARENT_ENV, error_line
from services.runtime.session import session_config
from services.runtime.shutdown import Shutdown
from services.runtime.stdio import line_atomic_stderr

GRACE = 1.5  # s between SIGTERM and SIGKILL
KILL_WAIT = 10.0  # s to wait for a SIGKILLed child before going on without it
#: s between SIGTERM and SIGKILL for the recorder: it takes what is still in flight (up to
#: 0.5 s), writes out its backlog and then the file's summary and footer, which on a loaded
#: machine took longer than GRACE (CI: a killed recorder left an MCAP without its footer)
RECORDER_GRACE = 5.0
BRAKE_WAIT = 0.5  # s of braked plant (recorded) after its watchdog trips, on a safe stop


class RefusedError(Exception):
    """``up`` cannot start: the reason is one line for the user."""


@dataclass
class Child:
    """One supervised process."""

    name: str
    host: str
    argv: list[str]
    proc: subprocess.Popen[bytes] | None = None
    restarts: int = 0
    next_start: float = 0.0
    started_at: float = 0.0
    history: list[int] = field(default_factory=list)  # exit codes

    @property
    def label(self) -> str:
        """``host/name``."""
        return f"{self.host}/{self.name}"


def _port_open(endpoint: str, timeout: float) -> bool:
    """Wait until a ``tcp/HOST:PORT`` endpoint accepts connections."""
    _, _, rest = endpoint.partition("/")
    host, _, port = rest.rpartition(":")
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host.strip("[]"), int(port)), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


def _udp_free(address: str) -> bool:
    """True if nothing is bound to the UDP ``HOST:PORT`` on this machine (so no emulator runs there)."""
    host, _, port = address.rpartition(":")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind((host, int(port)))
        except OSError:
            return False
    return True


def _tcp_taken(endpoint: str) -> bool:
    """True if something listens on the ``tcp/`` or ``tls/HOST:PORT`` endpoint on this machine."""
    proto, _, rest = endpoint.partition("/")
    host, _, port = rest.rpartition(":")
    if proto not in ("tcp", "tls") or not port.isdigit() or int(port) == 0:
        return False
    with socket.socket(socket.AF_INET6 if ":" in host.strip("[]") else socket.AF_INET) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # a TIME_WAIT socket is not "taken"
        try:
            s.bind((host.strip("[]"), int(port)))
        except OSError:
            return True
    return False


def live_services(deploy: LoadedDeploy, host: str, timeout: float = 1.0) -> list[str]:
    """Services of the deploy's robot holding a liveliness token, asked through ``host``'s router."""
    from contracts import Keys
    from services.common.robot import load_robot

    keys = Keys(load_robot(deploy.robot_path).name)
    with zenoh.open(session_config(deploy, host, mode="client")) as s:
        return sorted(live_on(s, keys, timeout))


def service_argv(name: str, deploy_path: Path | str, host: str) -> list[str]:
    """Command line of service ``name`` (or ``router``) of ``host`` (run options appended by the caller)."""
    return [sys.executable, "-m", "services.runtime.process", name, "--deploy", str(deploy_path), "--host", host]


class Launcher:
    """Supervises the routers and services of the chosen hosts of a deploy file."""

    def __init__(
        self, deploy: LoadedDeploy, hosts: list[str] | None, opts: ServiceOptions, quiet: bool = False
    ) -> None:
        self.deploy = deploy
        d = deploy.deploy
        self.hosts = hosts or list(d.hosts)
        for h in self.hosts:
            if h not in d.hosts:
                raise SystemExit(f"{deploy.path}: hosts: no host named {h!r}; hosts are {', '.join(d.hosts)}")
        self.opts = opts
        self.quiet = quiet
        self.routers = [Child("router", h, service_argv("router", deploy.path, h)) for h in self.hosts]
        self.services: list[Child] = []
        for h in self.hosts:
            board = d.board
            if (
                d.plant == "board"
                and board is not None
                and board.emulator
                and "plant" in d.hosts[h].services
                and _udp_free(board.address)
            ):
                # no robot and no emulator running yet: start the FMU-backed board emulator here
                argv = [sys.executable, "-m", "leadthrough.board_emulator", "--deploy", str(deploy.path)]
                argv += ["--seed", str(opts.seed)]
                if opts.q0 is not None:
                    argv.append(f"--q0={opts.q0[0]!r},{opts.q0[1]!r}")
                self.services.append(Child("board-emulator", h, argv))
            for name in d.processes_on(h):  # with servo: in_plant the plant's process runs position
                argv = [*service_argv(name, deploy.path, h), *opts.to_args()]
                self.services.append(Child(name, h, argv))
        self._stopping = False

    def say(self, text: str) -> None:
        """A status line on stderr."""
        if not self.quiet:
            print(f"[up] {text}", file=sys.stderr, flush=True)

    def warn(self, text: str) -> None:
        """A line on stderr even when quiet: something went wrong (a run's log must say it)."""
        print(f"[up] WARNING {text}", file=sys.stderr, flush=True)

    def _spawn(self, c: Child) -> None:
        env = {**os.environ, RESTART_ENV: str(c.restarts), PARENT_ENV: str(os.getpid())}
        c.proc = subprocess.Popen(
            c.argv, cwd=Path.cwd(), stdin=subprocess.DEVNULL, env=env, start_new_session=True
        )  # own session: a terminal's Ctrl-C reaches only the launcher, which stops each child once
        c.started_at = time.monotonic()
        self.say(f"started {c.label} pid={c.proc.pid}")

    def preflight(self) -> None:
        """Raise :class:`RefusedError` if a router endpoint of these hosts is taken (saying whether
        this robot's services are live behind it)."""
        d = self.deploy.deploy
        for h in self.hosts:
            for ep in d.hosts[h].router.listen:
                if not _tcp_taken(ep):
                    continue
                try:
                    live = live_services(self.deploy, h)
                except zenoh.ZError:
                    live = []
                if live:
                    raise RefusedError(
                        f"{ep} (router of host {h}) is taken and {', '.join(live)} are live on it: "
                        f"this deploy is already up (stop it first, or use other ports)"
                    )
                raise RefusedError(f"{ep} (router of host {h}) is taken by another program: free it or change the port")

    def start(self) -> None:
        """Start the routers (waiting for their ports), check the bus is free, then start the services."""
        self.preflight()
        for line in self.deploy.deploy.priority_inversions() + self.deploy.deploy.servo_over_bus():
            self.say(f"WARNING {line}")
        for r in self.routers:
            self._spawn(r)
            ep = self.deploy.deploy.hosts[r.host].router.listen[0]
            if not _port_open(ep, 10.0):
                raise RefusedError(f"the router of host {r.host} did not open {ep}")
        mine = {s for h in self.hosts for s in self.deploy.deploy.processes_on(h)}
        try:  # another run of this robot reachable through our routers (e.g. another host's)
            live = sorted(mine & set(live_services(self.deploy, self.hosts[0])))
        except zenoh.ZError:
            live = []
        if live:
            raise RefusedError(f"{', '.join(live)} of this robot are already live on the bus: another run is up")
        for c in self.services:
            self._spawn(c)

    def poll(self) -> int | None:
        """Restart crashed services; return an exit code once the run is over, else None."""
        pol = self.deploy.deploy.restart
        now = time.monotonic()
        for c in self.routers + self.services:
            if c.proc is None:
                if now >= c.next_start:
                    self._spawn(c)
                continue
            code = c.proc.poll()
            if code is None:
                continue
            c.history.append(code)
            c.proc = None
            if c.name == "plant" and code == 0:
                self.say(f"{c.label} finished the run")
                return 0
            if c.restarts >= pol.max_restarts:
                self.say(
                    f"{c.label} keeps crashing (exit {code}, restarted {c.restarts} times): "
                    "stopping the run safely (controllers first: the plant brakes)"
                )
                self._safe_stop()
                return 1
            backoff = min(pol.backoff_s * 2**c.restarts, pol.backoff_max_s)
            c.restarts += 1
            c.next_start = now + backoff
            self.say(f"{c.label} exited with {code}; restart {c.restarts} in {backoff:.2f} s")
        return None

    def _safe_stop(self) -> None:
        """Stop the controllers, give the plant's command watchdog time to brake, then stop the rest."""
        controllers = [c for c in self.services if c.name not in ("plant", "recorder", "board-emulator")]
        self._stop_group(controllers)
        if any(c.name == "plant" and c.proc is not None for c in self.services):
            d = self.deploy.deploy
            # lockstep: the plant first waits lockstep_wait for the command, then its watchdog brakes
            wait = (d.timeouts.lockstep_wait if d.mode == "lockstep" else 0.0) + d.timeouts.command_stale
            time.sleep(wait + BRAKE_WAIT)
        self.stop()

    def _stop_group(self, group: list[Child], grace: float = GRACE) -> None:
        """SIGTERM each live child of ``group`` once; SIGKILL those that outlive ``grace`` [s]."""
        live = [c for c in group if c.proc is not None and c.proc.poll() is None]
        for c in live:
            assert c.proc is not None
            c.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace
        for c in live:
            assert c.proc is not None
            try:
                c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.warn(f"{c.label} did not stop within {grace} s of SIGTERM: killing it")
                c.proc.kill()
                try:  # a SIGKILLed process is gone at once unless stuck in the kernel (state D)
                    c.proc.wait(timeout=KILL_WAIT)
                except subprocess.TimeoutExpired:
                    self.warn(f"{c.label} still there {KILL_WAIT:g} s after SIGKILL (stuck in the kernel?): leaving it")

    def stop(self) -> None:
        """SIGTERM every child (services first, the recorder after them, so it keeps their last
        Events, routers last), SIGKILL what outlives the grace period."""
        if self._stopping:
            return
        self._stopping = True
        started = any(c.history or c.proc is not None for c in self.routers + self.services)
        self._stop_group([c for c in self.services if c.name != "recorder"])
        self._stop_group([c for c in self.services if c.name == "recorder"], RECORDER_GRACE)
        self._stop_group(self.routers)
        if started:
            self.say("stopped")

    def run(self) -> int:
        """Start, supervise until the run ends or a signal arrives, stop; return the exit code."""
        line_atomic_stderr()  # its children share this stderr: one write per line, never interleaved
        shutdown.install()
        code = 0
        try:
            self.start()
            while True:
                res = self.poll()
                if res is not None:
                    code = res
                    break
                time.sleep(0.02)
        except Shutdown:
            code = 0
        except RefusedError as exc:
            print(f"up: {exc}", file=sys.stderr, flush=True)
            code = 1
        finally:
            self.stop()
        shutdown.ignore_from_now()  # done: a late signal must not raise inside the interpreter's exit
        return code


def check_options(deploy: LoadedDeploy, opts: ServiceOptions) -> None:
    """Raise ConfigError (one line) for run options that cannot work, before anything starts:
    an unknown or invalid scenario, a missing trajectory, an unwritable recording path, an
    initial pose outside the joint ranges."""
    from services.common.config import ConfigError
    from services.common.robot import load_robot
    from services.operator.core import check_scenario

    if opts.scenario:
        check_scenario(opts.scenario)
    if opts.trajectory and not Path(opts.trajectory).is_file():
        raise ConfigError(f"--trajectory: no such file {opts.trajectory}")
    if opts.record:
        folder = Path(opts.record).resolve().parent
        try:
            folder.mkdir(parents=True, exist_ok=True)  # the recorder would make it anyway
        except OSError as exc:
            raise ConfigError(f"--record: cannot make the folder of {opts.record}: {exc.strerror}") from None
        if not os.access(folder, os.W_OK | os.X_OK):
            raise ConfigError(f"--record: cannot write into {folder}")
    if opts.q0 is not None:
        robot = load_robot(deploy.robot_path)
        for i, (q, j) in enumerate(zip(opts.q0, robot.joints, strict=False)):
            lo, hi = j.range_deg
            if not math.radians(lo) <= q <= math.radians(hi):
                raise ConfigError(f"--q0: joint {i + 1} at {q} rad is outside its range [{lo}, {hi}] deg")


def up(deploy_path: str, hosts: list[str] | None, opts: ServiceOptions) -> int:
    """``leadthrough up``: check the options, then start and supervise."""
    deploy = load_deploy(deploy_path)
    check_options(deploy, opts)
    return Launcher(deploy, hosts, opts).run()


def _stats_line(name: str, up: bool, st: LoopStats | None) -> str:
    """One row of ``leadthrough status``."""
    if st is None:
        return f"{name:11s} {'up' if up else 'DOWN':5s} {'(no loop statistics yet)'}"
    worst = max(st.inputs.values(), key=lambda i: i.age_ms[1], default=None)
    age = (
        f"{worst.age_ms[0]:5.1f} {worst.age_ms[1]:6.1f} {worst.age_ms[2]:6.1f}"
        if worst
        else f"{'-':>5} {'-':>6} {'-':>6}"
    )
    stale = sum(i.stale for i in st.inputs.values())
    extra = ", ".join(f"{k} {v:.3g}" for k, v in sorted(st.extra.items()))
    return (
        f"{name:11s} {'up' if up else 'DOWN':5s} {st.rate_hz:7.0f} {st.cpu_percent:5.0f} {age} {stale:5d} "
        f"{st.dropped:6d} {st.inbox_depth:5d}  {extra}"
    )


def status(deploy_path: str, host: str | None, watch: float = 0.0) -> int:
    """``leadthrough status``: the live services of the deploy's robot (their liveliness tokens)
    and each one's loop statistics (rate, CPU, input age p50/p99/max, stale inputs, dropped
    messages, inbox depth); ``watch`` > 0 refreshes every that many seconds until Ctrl-C."""
    from contracts import Keys, LoopStats, decode
    from services.common.robot import load_robot

    deploy = load_deploy(deploy_path)
    h = host or next(iter(deploy.deploy.hosts))
    keys = Keys(load_robot(deploy.robot_path).name)
    conf = session_config(deploy, h, mode="client")
    expected = [s for hh in deploy.deploy.hosts for s in deploy.deploy.processes_on(hh)]
    latest: dict[str, LoopStats] = {}

    def _on_stats(sample: zenoh.Sample) -> None:
        sender = keys.sender_of(str(sample.key_expr))  # the key says who sent it, not the payload
        try:
            st = decode(LoopStats, sample.payload.to_bytes())
        except ValueError:
            return  # not ours to report: the services count what they reject
        if sender is not None and st.service == sender:
            latest[sender] = st

    shutdown.install()
    code = 1
    try:
        with zenoh.open(conf) as s:
            sub = s.declare_subscriber(f"{keys.root}/stats/*", _on_stats)
            try:
                while True:
                    time.sleep(max(watch, 1.2))  # LoopStats come about once a second
                    live = live_on(s, keys)
                    print(
                        f"{'service':11s} {'state':5s} {'rate/Hz':>7} {'cpu%':>5} {'age ms p50':>10} {'p99':>6} "
                        f"{'max':>6} {'stale':>5} {'droppd':>6} {'inbox':>5}"
                    )
                    for name in [*expected, *sorted(set(latest) - set(expected))]:
                        print(_stats_line(name, name in live, latest.get(name)))
                    code = 0 if all(name in live for name in expected) else 1
                    if watch <= 0:
                        break
                    print(flush=True)
            finally:
                sub.undeclare()
    except zenoh.ZError as exc:
        ep = ", ".join(deploy.deploy.hosts[h].router.listen)
        print(f"status: cannot reach the router of host {h} at {ep} ({error_line(exc)}): is it up?", file=sys.stderr)
        return 1
    except Shutdown:
        pass
    return code
