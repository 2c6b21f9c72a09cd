"""``leadthrough deploy systemd DEPLOY --host H``: systemd units for one host of a deploy file.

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
restarts them), and, for services the deploy file gives a real-time priority, the rights to
take it (``LimitRTPRIO``, ``CAP_SYS_NICE``, locked memory). The services read their
certificates from the deploy file's ``security.certs``; the units make sure nobody else can
read the state directory.
"""

from __future__ import annotations

import sys
from pathlib import Path

from services.common.deploy import LoadedDeploy
from services.common.robot import load_robot


def _quote(arg: str) -> str:
    """An ExecStart argument, quoted when it needs to be (systemd.service "Command lines")."""
    if arg and all(c.isalnum() or c in "/._-=,:+@" for c in arg):
        return arg
    return '"' + arg.replace("\\", "\\\\").replace('"', '\\"') + '"'


def units(
    deploy: LoadedDeploy, host: str, *, python: str | None = None, user: str | None = None, workdir: Path | None = None
) -> dict[str, str]:
    """File name -> text of the systemd units of ``host``."""
    d = deploy.deploy
    if host not in d.hosts:
        raise SystemExit(f"{deploy.path}: hosts: no host named {host!r}; hosts are {', '.join(d.hosts)}")
    robot = load_robot(deploy.robot_path).name
    py = python or sys.executable
    wd = workdir or Path(__file__).resolve().parents[1]
    state = f"/var/lib/leadthrough/{robot}"
    pol = d.restart
    base = f"leadthrough-{robot}"
    router_unit = f"{base}-{host}-router.service"
    target = f"{base}-{host}.target"

    def exec_start(name: str, extra: list[str]) -> str:
        argv = [py, "-m", "services.runtime.process", name, "--deploy", str(deploy.path), "--host", host, *extra]
        return " ".join(_quote(a) for a in argv)

    def common(description: str) -> list[str]:
        lines = [
            "[Unit]",
            f"Description={description}",
            "After=network-online.target",
            "Wants=network-online.target",
            f"PartOf={target}",
            f"StartLimitIntervalSec={max(60, round(pol.backoff_max_s * (pol.max_restarts + 1)))}",
            f"StartLimitBurst={pol.max_restarts + 1}",
        ]
        return lines

    def service_section(extra: list[str]) -> list[str]:
        lines = [
            "",
            "[Service]",
            "Type=simple",
            f"WorkingDirectory={wd}",
            "Environment=PYTHONUNBUFFERED=1",
            "Restart=on-failure",
            f"RestartSec={pol.backoff_s:g}",
            "KillSignal=SIGTERM",
            "TimeoutStopSec=5",
            f"StateDirectory=leadthrough/{robot}",
            "StateDirectoryMode=0700",
            "UMask=0077",
            "NoNewPrivileges=yes",
            "PrivateTmp=yes",
        ]
        if user:
            lines.append(f"User={user}")
        return lines + extra

    def realtime(name: str) -> list[str]:
        """What a process needs to take SCHED_FIFO itself (services.runtime.process.set_priority)."""
        prio = d.priority_of(name)
        if prio <= 0:
            return []
        caps = ["AmbientCapabilities=CAP_SYS_NICE", "CapabilityBoundingSet=CAP_SYS_NICE"]
        return [f"LimitRTPRIO={prio}", "LimitMEMLOCK=infinity", *caps]

    out: dict[str, str] = {}
    r = [*common(f"leadthrough {robot}: Zenoh router of host {host}")]
    r += service_section([f"ExecStart={exec_start('router', [])}", *realtime("router")])
    r += ["", "[Install]", f"WantedBy={target}", ""]
    out[router_unit] = "\n".join(r)
    wanted = [router_unit]
    for name in d.processes_on(host):  # with servo: in_plant, no unit of its own for position
        extra = [f"ExecStart={exec_start(name, ['--state-dir', state])}", *realtime(name)]
        u = common(f"leadthrough {robot}: {name} service on host {host}")
        u += [f"BindsTo={router_unit}", f"After={router_unit}"]
        u += service_section(extra)
        u += ["", "[Install]", f"WantedBy={target}", ""]
        unit = f"{base}-{name}.service"
        out[unit] = "\n".join(u)
        wanted.append(unit)
    out[target] = "\n".join(
        [
            "[Unit]",
            f"Description=leadthrough {robot}: everything of host {host} ({deploy.path.name})",
            f"Wants={' '.join(wanted)}",
            "",
            "[Install]",
            "WantedBy=multi-user.target",
            "",
        ]
    )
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
