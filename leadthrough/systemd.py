"""``leadthrough deploy systemd DEPLOY --host H``: hardened systemd units for one host of a deploy file.

On a shop-floor PC the services run under systemd rather than ``leadthrough up`` (which stays
the development launcher). Per host: one unit for its Zenoh router, one per service it runs,
and a target that wants them all::

    leadthrough-<robot>-<host>.target
    leadthrough-<robot>-<host>-router.service
    leadthrough-<robot>-<service>.service ...

The units run the same entry point as the launcher (``python -m services.runtime.process``),
with the deploy file's restart policy (``Restart=on-failure``, ``RestartSec`` = the first
backoff, ``StartLimitBurst`` = ``max_restarts`` + 1; a doubling backoff, ``RestartSteps``, needs
systemd 254, newer than Debian 12's), services bound to their router (a router restart
restarts them).

Hardening (:data:`HARDENING`; ``systemd-analyze security`` rates each unit, :func:`exposure`):

* **One user per unit, one key per user.** ``DynamicUser=yes``: each unit runs as a transient
  user of its own, which cannot read the certificate folder (keys 0600 root). systemd reads the
  unit's own files as root (``LoadCredential=``, each under its file name: the CA certificate,
  the identity's certificate and key, the host's deny list; a board plant's ``board.key_file``
  as ``board.key``) into a folder only that unit reads; the process finds them through
  ``$CREDENTIALS_DIRECTORY`` (:func:`services.runtime.process.use_credentials`). So the
  certificates must exist before the units start (``leadthrough certs``); ``security.create``
  is ignored under systemd.
* **Read-only system.** ``ProtectSystem=strict``, ``ProtectHome`` (``read-only`` when the
  interpreter or the code lives under a home folder, else ``yes``), ``PrivateTmp``,
  ``PrivateDevices``; a service writes only its ``StateDirectory``
  (``/var/lib/leadthrough/<robot>/<service>``: the plant's epoch, the sensor's force bias; the
  recorder works in its own, so its runs and taught paths land in ``.../recorder/out/runs``).
* **No privileges.** ``NoNewPrivileges``, an empty ``CapabilityBoundingSet``, and for a
  service with a real-time priority (realtime mode) only ``CAP_SYS_NICE`` (ambient) with
  ``LimitRTPRIO`` at its priority; every other unit gets ``RestrictRealtime`` and
  ``PrivateUsers``. Nothing locks memory, so no ``CAP_IPC_LOCK`` / ``LimitMEMLOCK``.
* **Narrow kernel interface.** ``SystemCallFilter=@system-service`` minus ``@privileged``,
  native architecture only, ``MemoryDenyWriteExecute`` (CPython, numpy, fmpy's FMU and zenoh
  run under the kernel's equivalent, ``PR_SET_MDWE``), ``LockPersonality``, the kernel
  tunables, modules, logs, clock, hostname and cgroups protected, no namespaces, no SUID/SGID
  files, other processes hidden in ``/proc``. Sockets: ``AF_INET``, ``AF_INET6``, ``AF_UNIX``
  and ``AF_NETLINK`` (zenoh lists the interfaces through a ``NETLINK_ROUTE`` socket at start).
  Not set: ``ProcSubset=pid`` (the FMU plant reads ``/proc/mounts``), ``IPAddressDeny`` (peers
  open direct links to each other's addresses, which the deploy file does not all name).

``python -m leadthrough.systemd DEPLOY --host H`` writes the units and prints each service
unit's exposure.
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from services.common import security
from services.common.deploy import LoadedDeploy, load_deploy
from services.common.robot import load_robot
from services.runtime.process import BOARD_KEY_CREDENTIAL

#: Directives of every unit (the per-unit ones, users, capabilities and files, are added in :func:`units`).
HARDENING = (
    "NoNewPrivileges=yes",
    "ProtectSystem=strict",
    "PrivateTmp=yes",
    "PrivateDevices=yes",
    "ProtectKernelTunables=yes",
    "ProtectKernelModules=yes",
    "ProtectKernelLogs=yes",
    "ProtectControlGroups=yes",
    "ProtectClock=yes",
    "ProtectHostname=yes",
    "ProtectProc=invisible",
    "RestrictAddressFamilies=AF_INET AF_INET6 AF_UNIX AF_NETLINK",
    "RestrictNamespaces=yes",
    "RestrictSUIDSGID=yes",
    "LockPersonality=yes",
    "MemoryDenyWriteExecute=yes",
    "RemoveIPC=yes",
    "PrivateIPC=yes",
    "PrivateMounts=yes",
    "KeyringMode=private",
    "UMask=0077",
    "SystemCallArchitectures=native",
    "SystemCallFilter=@system-service",
    "SystemCallFilter=~@privileged",
    "SystemCallErrorNumber=EPERM",
)
#: Where a home folder may hide the interpreter or the code (``ProtectHome=yes`` hides these).
HOME_DIRS = (Path("/home"), Path("/root"), Path("/run/user"))
_EXPOSURE = re.compile(r"Overall exposure level for (\S+): ([0-9.]+)")


def _quote(arg: str) -> str:
    """An ExecStart argument, quoted when it needs to be (systemd.service "Command lines")."""
    if arg and all(c.isalnum() or c in "/._-=,:+@" for c in arg):
        return arg
    return '"' + arg.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _under_home(paths: Iterable[Path]) -> bool:
    """True if any of ``paths`` lies under a home folder (:data:`HOME_DIRS`)."""
    return any(p.is_relative_to(h) for p in paths for h in HOME_DIRS)


def closed_to_others(paths: Iterable[Path]) -> Path | None:
    """The first folder on the way to one of ``paths`` that users other than its owner cannot
    enter (no ``o+x``), or None. A unit's transient user has no groups and no capabilities: an
    interpreter or code behind such a folder (``/root/.pyenv`` in a 0700 ``/root``) cannot start."""
    for p in paths:
        for folder in reversed(Path(p).absolute().parents):
            try:
                if not folder.stat().st_mode & 0o001:
                    return folder
            except OSError:
                return folder
    return None


def identity_of(name: str, host: str) -> str:
    """The certificate identity of unit ``name`` (a service, or ``router``) on ``host``."""
    return security.router_identity(host) if name == "router" else name


def credentials(deploy: LoadedDeploy, host: str, name: str) -> list[str]:
    """The ``LoadCredential=`` lines of unit ``name`` on ``host``: its own TLS files only.

    Each file is handed over under its file name, which is what
    :func:`services.runtime.process.use_credentials` looks for in the credentials folder.
    """
    d = deploy.deploy
    files: list[tuple[str, Path]] = []
    if not d.security.insecure_no_tls:
        folder = security.host_dir(deploy.certs_dir, host)
        p = security.cert_paths(folder, identity_of(name, host))
        files += [(f.name, f) for f in (p.ca, p.cert, p.key, folder / security.DENY_FILE)]
    if name == "plant" and d.plant == "board":
        files.append((BOARD_KEY_CREDENTIAL, deploy.board_key_path))
    return [f"LoadCredential={cred}:{path}" for cred, path in files]


@dataclass(frozen=True)
class _Host:
    """What every unit of one host shares: the deploy file, the interpreter and working folder,
    the unit names and the user the units run as."""

    deploy: LoadedDeploy
    host: str
    robot: str
    py: str
    wd: Path
    user: str | None
    protect_home: str

    @property
    def base(self) -> str:
        return f"leadthrough-{self.robot}"

    @property
    def router_unit(self) -> str:
        return f"{self.base}-{self.host}-router.service"

    @property
    def target(self) -> str:
        return f"{self.base}-{self.host}.target"

    def exec_start(self, name: str, extra: list[str]) -> str:
        """The ``ExecStart=`` command line of unit ``name`` (the launcher's entry point)."""
        argv = [self.py, "-m", "services.runtime.process", name, "--deploy", str(self.deploy.path), "--host", self.host]
        return " ".join(_quote(a) for a in [*argv, *extra])

    def unit_section(self, description: str) -> list[str]:
        """The ``[Unit]`` section: part of the host's target, the restart limit of the deploy's policy."""
        pol = self.deploy.deploy.restart
        return [
            "[Unit]",
            f"Description={description}",
            "After=network-online.target",
            "Wants=network-online.target",
            f"PartOf={self.target}",
            f"StartLimitIntervalSec={max(60, round(pol.backoff_max_s * (pol.max_restarts + 1)))}",
            f"StartLimitBurst={pol.max_restarts + 1}",
        ]

    def service_section(self, name: str, extra: list[str], cwd: Path | str) -> list[str]:
        """The ``[Service]`` section of unit ``name``: restart policy, :data:`HARDENING`, the
        capabilities its priority needs, its credentials, then ``extra``."""
        d = self.deploy.deploy
        prio = d.priority_of(name)
        lines = [
            "",
            "[Service]",
            "Type=simple",
            f"WorkingDirectory={cwd}",
            f"Environment=PYTHONUNBUFFERED=1 PYTHONDONTWRITEBYTECODE=1 PYTHONPATH={self.wd}",
            "Restart=on-failure",
            f"RestartSec={d.restart.backoff_s:g}",
            "KillSignal=SIGTERM",
            "TimeoutStopSec=5",
            f"User={self.user}" if self.user else "DynamicUser=yes",
            *HARDENING,
            f"ProtectHome={self.protect_home}",
        ]
        if prio > 0:  # what a process needs to take SCHED_FIFO itself (services.runtime.process.set_priority)
            lines += [f"LimitRTPRIO={prio}", "CapabilityBoundingSet=CAP_SYS_NICE", "AmbientCapabilities=CAP_SYS_NICE"]
        else:
            lines += ["CapabilityBoundingSet=", "RestrictRealtime=yes", "PrivateUsers=yes"]
        return lines + credentials(self.deploy, self.host, name) + extra

    def install_section(self) -> list[str]:
        """The ``[Install]`` section of a router or service unit: wanted by the host's target."""
        return ["", "[Install]", f"WantedBy={self.target}", ""]

    def router(self) -> str:
        """The text of the host's router unit."""
        r = self.unit_section(f"leadthrough {self.robot}: Zenoh router of host {self.host}")
        r += self.service_section("router", [f"ExecStart={self.exec_start('router', [])}"], self.wd)
        return "\n".join(r + self.install_section())

    def service(self, name: str) -> str:
        """The text of service ``name``'s unit: bound to the router, its own state folder."""
        own = f"leadthrough/{self.robot}/{name}"
        extra = [f"StateDirectory={own}", "StateDirectoryMode=0700"]
        extra.append(f"ExecStart={self.exec_start(name, ['--state-dir', f'/var/lib/{own}'])}")
        # the recorder writes out/runs/... (and taught/ beside it) below its working folder
        cwd = f"/var/lib/{own}" if name == "recorder" else self.wd
        u = self.unit_section(f"leadthrough {self.robot}: {name} service on host {self.host}")
        u += [f"BindsTo={self.router_unit}", f"After={self.router_unit}"]
        u += self.service_section(name, extra, cwd)
        return "\n".join(u + self.install_section())

    def target_unit(self, wanted: list[str]) -> str:
        """The text of the host's target, which wants the units ``wanted``."""
        return "\n".join(
            [
                "[Unit]",
                f"Description=leadthrough {self.robot}: everything of host {self.host} ({self.deploy.path.name})",
                f"Wants={' '.join(wanted)}",
                "",
                "[Install]",
                "WantedBy=multi-user.target",
                "",
            ]
        )


def units(
    deploy: LoadedDeploy, host: str, *, python: str | None = None, user: str | None = None, workdir: Path | None = None
) -> dict[str, str]:
    """File name -> text of the systemd units of ``host``.

    ``user``: run every unit as this existing user instead of a transient user per unit
    (``DynamicUser``); the credentials still hold each unit's own key, but units of one user
    can read each other's.
    """
    d = deploy.deploy
    if host not in d.hosts:
        raise SystemExit(f"{deploy.path}: hosts: no host named {host!r}; hosts are {', '.join(d.hosts)}")
    py = python or sys.executable
    wd = workdir or Path(__file__).resolve().parents[1]
    code = [Path(py).absolute(), Path(py).resolve(), wd, deploy.path, deploy.robot_path]
    if python is None:
        code.append(Path(sys.base_prefix))
    protect_home = "read-only" if _under_home(code) else "yes"
    h = _Host(deploy, host, load_robot(deploy.robot_path).name, py, wd, user, protect_home)
    out = {h.router_unit: h.router()}
    for name in d.processes_on(host):  # with servo: in_plant, no unit of its own for position
        out[f"{h.base}-{name}.service"] = h.service(name)
    out[h.target] = h.target_unit(list(out))
    return out


def write_units(
    deploy: LoadedDeploy, host: str, out_dir: Path, *, python: str | None = None, user: str | None = None
) -> list[Path]:
    """Write :func:`units` into ``out_dir``; returns the files written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in units(deploy, host, python=python, user=user).items():
        p = out_dir / name
        p.write_text(text)
        written.append(p)
    return written


def exposure(unit_files: Iterable[Path]) -> dict[str, float]:
    """Unit name -> the exposure ``systemd-analyze security --offline=yes`` gives each service
    unit file (0 = fully confined .. 10 = not at all; <= 3.9 is "OK"). Raises RuntimeError
    without systemd-analyze (systemd >= 250, for ``--offline``)."""
    exe = shutil.which("systemd-analyze")
    if exe is None:
        raise RuntimeError("no systemd-analyze (apt-get install systemd)")
    files = sorted(str(p) for p in unit_files if str(p).endswith(".service"))
    if not files:
        return {}
    r = subprocess.run([exe, "security", "--offline=yes", "--no-pager", *files], capture_output=True, text=True)
    found = {m.group(1): float(m.group(2)) for m in _EXPOSURE.finditer(r.stdout + r.stderr)}
    missing = [f for f in files if Path(f).name not in found]
    if missing:
        raise RuntimeError(f"systemd-analyze security rated no {', '.join(missing)}:\n{r.stdout}{r.stderr}")
    return found


def main(argv: Sequence[str] | None = None) -> int:
    """Write the units of one host and print the exposure of each service unit."""
    p = argparse.ArgumentParser(prog="python -m leadthrough.systemd", description=main.__doc__)
    p.add_argument("deploy", help="deploy YAML")
    p.add_argument("--host", required=True, help="the host of the deploy file")
    p.add_argument("--out", default="out/systemd", help="folder for the units")
    p.add_argument("--user", default=None, help="one existing user for every unit (default: one transient user each)")
    a = p.parse_args(argv)
    written = write_units(load_deploy(a.deploy), a.host, Path(a.out), user=a.user)
    try:
        rated = exposure(written)
    except RuntimeError as exc:
        print(f"systemd: {exc}", file=sys.stderr)
        return 1
    for unit, level in sorted(rated.items()):
        print(f"{level:4.1f}  {unit}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
