"""Entry point of one service process: ``python -m services.runtime.process NAME --deploy F --host H [run options]``.

NAME is a service of the deploy file, or ``router`` for the host's Zenoh router.
"""

from __future__ import annotations

import argparse
import ctypes
import functools
import importlib
import os
import re
import signal
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import zenoh

from contracts.graph import CLEAN_EXIT, SERVICES, SERVO_PLACEMENT
from services.common.config import ConfigError
from services.common.deploy import LoadedDeploy, load_deploy
from services.runtime import shutdown
from services.runtime.acl_log import audit_stderr
from services.runtime.node import Node
from services.runtime.options import ServiceOptions, add_service_arguments, service_options
from services.runtime.session import session_config
from services.runtime.shutdown import Shutdown
from services.runtime.stdio import line_atomic_stderr

Runner = Callable[[Node, ServiceOptions], None]

#: Environment variable the launcher sets on its children: its own pid (see :func:`die_with_parent`).
PARENT_ENV = "LEADTHROUGH_PARENT"
_PR_SET_PDEATHSIG = 1  # linux/prctl.h
_RUST_LOCATION = re.compile(r"\s*\bat \S+\.rs:\d+\.?")
#: Set by systemd for a unit with ``LoadCredential=`` (systemd.exec(5)): the folder of its credentials.
CREDENTIALS_ENV = "CREDENTIALS_DIRECTORY"
#: Credential name of the board link's pre-shared key (``board.key_file``) in a plant unit.
BOARD_KEY_CREDENTIAL = "board.key"


def die_with_parent(clean: bool = True) -> None:
    """Get a signal when the launcher that started this process dies (even by SIGKILL).

    Linux ``prctl(PR_SET_PDEATHSIG, sig)`` through ctypes; SIGTERM with ``clean`` (the process
    still shuts down in order: the services of :data:`contracts.graph.CLEAN_EXIT`), else
    SIGKILL (gone at once: the controllers, whose loss the plant's command watchdog turns into
    a brake within 10 ms). Only when started by the launcher (``LEADTHROUGH_PARENT`` set); if the launcher is
    already gone, the signal is sent at once.
    """
    parent = int(os.environ.get(PARENT_ENV, "0") or 0)
    if not parent or not sys.platform.startswith("linux"):
        return
    sig = signal.SIGTERM if clean else signal.SIGKILL
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
        print(f"cannot ask to die with the launcher: errno {ctypes.get_errno()}", file=sys.stderr)
    if os.getppid() != parent:  # the launcher died before prctl: nobody will signal us
        os.kill(os.getpid(), sig)


def use_credentials(deploy: LoadedDeploy, host: str) -> bool:
    """Read this process's secrets from systemd's credentials folder, if it has one.

    The hardened units (:mod:`leadthrough.systemd`) run every service as its own transient user
    that cannot read the certificate folder. systemd, as root, reads the unit's own files
    (``LoadCredential=``: its CA certificate, certificate, key and the host's deny list, each under
    its file name; a plant's board key as ``board.key``) into a folder only that unit can read,
    named by ``$CREDENTIALS_DIRECTORY``. With that variable set, for the life of the process:

    * ``deploy.own_certs``, the folder of this process's identity and deny list (whose files
      ``security.cert_paths`` names): the credentials folder;
    * ``deploy.board_key_path``: the ``board.key`` credential, when there;
    * ``security.create``: off (the folder is read-only; the certificates are made beforehand).

    Without the variable (``leadthrough up``, the tests) nothing changes. Returns True if the
    credentials folder is used.
    """
    folder = os.environ.get(CREDENTIALS_ENV, "")
    if not folder:
        return False
    creds = Path(folder)
    deploy.own_certs = creds
    if (creds / BOARD_KEY_CREDENTIAL).is_file():
        deploy.board_key_path = creds / BOARD_KEY_CREDENTIAL
    sec = deploy.deploy.security
    if sec.create:
        deploy.deploy = deploy.deploy.model_copy(update={"security": sec.model_copy(update={"create": False})})
    return True


def error_line(exc: BaseException) -> str:
    """One line for the user from an exception: no traceback, no Rust source location."""
    text = _RUST_LOCATION.sub("", str(exc)).strip()
    return " ".join(text.split()) or type(exc).__name__


def run_router(deploy_path: str, host: str) -> int:
    """Run the host's Zenoh router (a Python session in router mode) until SIGTERM/SIGINT.

    Zenoh's warnings (a TLS peer refused: no certificate, unknown CA) go to stderr; with
    ``security.audit_denied`` so do the access-control refusals (see :mod:`services.runtime.acl_log`).
    """
    deploy = load_deploy(deploy_path)
    use_credentials(deploy, host)
    shutdown.install()
    set_priority("router", deploy.deploy.priority_of("router"))  # before the session: its threads inherit it
    sec = deploy.deploy.security
    audit_stderr(f"[router] {host}")
    if sec.audit_denied and not sec.insecure_no_tls:
        zenoh.init_log_from_env_or("warn,zenoh::net::routing::interceptor::access_control=trace")
    else:
        zenoh.init_log_from_env_or("warn")
    try:
        with zenoh.open(session_config(deploy, host, mode="router")):
            print(
                f"[router] {host}: listening on {deploy.deploy.hosts[host].router.listen}", file=sys.stderr, flush=True
            )
            while True:
                time.sleep(1.0)
    except Shutdown:
        shutdown.ignore_from_now()
        return 0


def set_priority(name: str, priority: int) -> None:
    """Run this process under SCHED_FIFO at ``priority`` (1-99; 0: leave it alone).

    Called before the Zenoh session opens, so its threads inherit the policy. Without the
    privilege (not root, no CAP_SYS_NICE, or a container that forbids it) the service runs
    at normal priority and says so.
    """
    if priority <= 0:
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as exc:
        print(
            f"[{name}] cannot take real-time priority {priority} ({exc}); running at normal priority",
            file=sys.stderr,
            flush=True,
        )


def with_servo(serve: Callable[..., None], name: str, deploy: LoadedDeploy) -> Runner:
    """Service ``name``'s ``serve``, given the servo loop its process runs when the deploy
    file's ``servo`` placement puts one there (:data:`contracts.graph.SERVO_PLACEMENT`)."""
    placed = SERVO_PLACEMENT.get(deploy.deploy.servo)
    if placed is None or placed.host != name:
        return serve
    module, _, attr = placed.loop.partition(":")
    return functools.partial(serve, servo=getattr(importlib.import_module(module), attr))


def run_service(name: str, deploy_path: str, host: str, opts: ServiceOptions) -> int:
    """Run service ``name`` until it finishes (the plant, with a duration) or is shut down."""
    if name not in SERVICES:
        raise SystemExit(f"unknown service {name!r}; services are {', '.join(SERVICES)}")
    serve = importlib.import_module(f"services.{name}.node").serve
    deploy = load_deploy(deploy_path)
    use_credentials(deploy, host)
    runner = with_servo(serve, name, deploy)
    set_priority(name, deploy.deploy.priority_of(name))
    try:
        with Node(name, deploy, host) as node:
            runner(node, opts)
    except Shutdown:
        pass
    shutdown.ignore_from_now()  # done: a late signal must not raise inside the interpreter's exit
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Parse arguments and run one service or the router."""
    p = argparse.ArgumentParser(prog="python -m services.runtime.process", description=__doc__)
    p.add_argument("name", help="service name, or 'router'")
    p.add_argument("--deploy", required=True)
    p.add_argument("--host", required=True)
    add_service_arguments(p)
    a = p.parse_args(argv)
    line_atomic_stderr()
    die_with_parent(clean=a.name in CLEAN_EXIT)
    try:
        if a.name == "router":
            return run_router(a.deploy, a.host)
        return run_service(a.name, a.deploy, a.host, service_options(a))
    except ConfigError as exc:
        print(f"{a.name}: {exc}", file=sys.stderr)
        return 2
    except zenoh.ZError as exc:  # e.g. the router's port is taken: one line, no Rust path
        print(f"{a.name}: {error_line(exc)}", file=sys.stderr)
        return 1
    except OSError as exc:  # e.g. a recording that cannot be written
        print(f"{a.name}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
