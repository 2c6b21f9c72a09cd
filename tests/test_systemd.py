"""``leadthrough deploy systemd``: units for one host of a deploy file, checked by systemd-analyze."""

from __future__ import annotations

import grp
import json
import os
import pwd
import re
import shlex
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import zenoh

from contracts import Keys
from leadthrough.sandbox import ROOT, isolated_deploy
from leadthrough.systemd import HARDENING, exposure, identity_of, units, write_units
from services.common import security
from services.common.config import DEPLOY_DIR
from services.common.deploy import LoadedDeploy, load_deploy
from services.common.robot import load_robot
from services.runtime.liveliness import live_on
from services.runtime.session import session_config

#: The highest ``systemd-analyze security`` exposure a generated service unit may have. Measured:
#: 1.5 (lockstep), 1.9 (realtime: CAP_SYS_NICE, no RestrictRealtime/PrivateUsers); the units
#: without hardening (root, no sandbox) rate 9.2 "UNSAFE".
MAX_EXPOSURE = 2.0
#: (deploy file, host) of the shipped deploys.
SHIPPED = [("single-host.yaml", "local"), ("two-host.yaml", "rt"), ("two-host.yaml", "supervisory")]


def _analyze_offline() -> str | None:
    """Why ``systemd-analyze security --offline`` cannot run here, or None if it can."""
    exe = shutil.which("systemd-analyze")
    if exe is None:
        return "no systemd-analyze (apt-get install systemd)"
    out = subprocess.run([exe, "--version"], capture_output=True, text=True).stdout
    m = re.match(r"systemd (\d+)", out)
    if not m or int(m.group(1)) < 250:
        return f"systemd-analyze older than 250 has no --offline: {out.splitlines()[:1]}"
    return None


def _deploys(tmp_path: Path) -> list[tuple[LoadedDeploy, str]]:
    """The shipped deploys as they are (lockstep) and in realtime mode (SCHED_FIFO units)."""
    out = []
    for i, (f, host) in enumerate(SHIPPED):
        out.append((load_deploy(DEPLOY_DIR / f), host))
        rt = isolated_deploy(DEPLOY_DIR / f, tmp_path / f"rt{i}", mode="realtime", isolate=False)
        out.append((load_deploy(rt), host))
    return out


def test_units_of_the_rt_host(tmp_path: Path) -> None:
    dep = load_deploy(isolated_deploy(DEPLOY_DIR / "two-host.yaml", tmp_path, mode="realtime", isolate=False))
    files = {p.name: p.read_text() for p in write_units(dep, "rt", tmp_path / "units")}
    target = files.pop("leadthrough-fum_scara-rt.target")
    router = files.pop("leadthrough-fum_scara-rt-router.service")
    # servo: in_plant (the shipped default): the plant's process runs the position controller
    assert set(files) == {f"leadthrough-fum_scara-{s}.service" for s in ("plant", "sensor")}
    for name in (*files, "leadthrough-fum_scara-rt-router.service"):
        assert name in target
    assert "services.runtime.process router" in router and "--host rt" in router
    plant = files["leadthrough-fum_scara-plant.service"]
    assert "BindsTo=leadthrough-fum_scara-rt-router.service" in plant
    assert "Restart=on-failure" in plant and "RestartSec=0.2" in plant and "StartLimitBurst=6" in plant
    assert "LimitRTPRIO=60" in plant and "CAP_SYS_NICE" in plant  # realtime: the servo path's priority
    assert "LimitRTPRIO=55" in files["leadthrough-fum_scara-sensor.service"]  # the hand chain, below the servo
    assert "LimitRTPRIO=65" in router  # between hosts every message passes the routers: above every service
    assert f"--deploy {dep.path}" in plant
    own = load_deploy(isolated_deploy(DEPLOY_DIR / "two-host.yaml", tmp_path / "p", overrides={"servo": "process"}))
    assert "leadthrough-fum_scara-position.service" in {p.name for p in write_units(own, "rt", tmp_path / "p" / "u")}
    if shutil.which("systemd-analyze") is None:
        pytest.skip("no systemd-analyze to verify the units")
    r = subprocess.run(
        ["systemd-analyze", "verify", *sorted(str(p) for p in (tmp_path / "units").iterdir())],
        capture_output=True,
        text=True,
    )
    problems = [ln for ln in (r.stdout + r.stderr).splitlines() if "leadthrough-" in ln]
    assert r.returncode == 0 and not problems, r.stdout + r.stderr


def test_unknown_host_is_refused(tmp_path: Path) -> None:
    with pytest.raises(SystemExit, match="no host named"):
        write_units(load_deploy(DEPLOY_DIR / "two-host.yaml"), "nowhere", tmp_path)


def test_units_are_hardened_and_load_only_their_own_key(tmp_path: Path) -> None:
    for n, (dep, host) in enumerate(_deploys(tmp_path)):
        files = write_units(dep, host, tmp_path / f"u{n}")
        for p in files:
            if not p.name.endswith(".service"):
                continue
            text = p.read_text()
            lines = text.splitlines()
            name = "router" if p.name.endswith("-router.service") else p.name.split("-")[-1].removesuffix(".service")
            where = f"{dep.path.name} {host} {p.name}"
            for directive in (*HARDENING, "DynamicUser=yes"):
                assert directive in lines, f"{where}: no {directive}"
            assert any(ln.startswith("ProtectHome=") for ln in lines), where
            assert "User=" not in text.replace("DynamicUser=", ""), where
            prio = dep.deploy.priority_of(name)
            caps = [ln for ln in lines if ln.startswith(("CapabilityBoundingSet=", "AmbientCapabilities="))]
            if prio > 0:
                assert caps == ["CapabilityBoundingSet=CAP_SYS_NICE", "AmbientCapabilities=CAP_SYS_NICE"], where
                assert f"LimitRTPRIO={prio}" in lines, where
            else:
                assert caps == ["CapabilityBoundingSet="], where
                assert "RestrictRealtime=yes" in lines and "PrivateUsers=yes" in lines, where
            assert "LimitMEMLOCK" not in text, where
            # its own key, certificate, the CA certificate and the deny list of its host: nothing else
            folder = security.host_dir(dep.certs_dir, host)
            own = security.cert_paths(folder, identity_of(name, host))
            want = {f"LoadCredential={f.name}:{f}" for f in (own.ca, own.cert, own.key, folder / security.DENY_FILE)}
            assert {ln for ln in lines if ln.startswith("LoadCredential=")} == want, where
            assert sum(ln.endswith(".key") for ln in lines if ln.startswith("LoadCredential=")) == 1, where
            if name != "router":
                state = f"/var/lib/leadthrough/fum_scara/{name}"
                assert f"StateDirectory=leadthrough/fum_scara/{name}" in lines, where
                assert f"--state-dir {state}" in text, where
                if name == "recorder":  # its recordings and taught paths, below its working folder
                    assert f"WorkingDirectory={state}" in lines, where


def test_exposure_of_every_unit(tmp_path: Path) -> None:
    why = _analyze_offline()
    if why:
        pytest.skip(why)
    for n, (dep, host) in enumerate(_deploys(tmp_path)):
        files = write_units(dep, host, tmp_path / f"u{n}")
        rated = exposure(files)
        assert len(rated) == sum(p.name.endswith(".service") for p in files)
        over = {u: e for u, e in rated.items() if e > MAX_EXPOSURE}
        assert not over, f"{dep.path.name} {host}: exposure above {MAX_EXPOSURE}: {over}"
    # the threshold tells: the same units without the sandbox (as they were: root, no hardening) fail it
    bare = tmp_path / "bare"
    bare.mkdir()
    for p in files:
        if p.name.endswith(".service"):
            keep = [ln for ln in p.read_text().splitlines() if ln.split("=", 1)[0] not in _SANDBOX]
            (bare / p.name).write_text("\n".join(keep) + "\n")
    assert all(e > MAX_EXPOSURE for e in exposure(bare.iterdir()).values())


#: The directives that make up the sandbox (removed for the comparison above).
_SANDBOX = {ln.split("=", 1)[0] for ln in HARDENING} | {
    "DynamicUser",
    "ProtectHome",
    "CapabilityBoundingSet",
    "AmbientCapabilities",
    "RestrictRealtime",
    "PrivateUsers",
}


# ------------------------------------------------------------------ the units' users, for real
#: What systemd's ``DynamicUser=`` would pick: uids (and gids of the same number) from here on
#: that no account, group or process has.
FIRST_UID = 61001
#: The environment systemd gives a unit before its ``Environment=`` lines.
_BASE_ENV = {"PATH": "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin", "LANG": "C.UTF-8", "HOME": "/"}
#: Probe run as a unit's user: ``open()`` each file / list each folder given, print what happened.
_PROBE = """
import json, os, sys
out = {}
for p in sys.argv[1:]:
    try:
        if os.path.isdir(p):
            os.listdir(p)
        else:
            open(p, "rb").close()
        out[p] = "read"
    except OSError as exc:
        out[p] = type(exc).__name__
print(json.dumps(out))
"""


def _unused_ids(n: int) -> list[int]:
    """``n`` numbers, each free as a uid and as a gid and owning no running process."""
    running = set()
    for status in Path("/proc").glob("[0-9]*/status"):
        try:
            running |= {
                int(x)
                for ln in status.read_text().splitlines()
                if ln.startswith(("Uid:", "Gid:"))
                for x in ln.split()[1:]
            }
        except (OSError, ValueError):
            continue
    out: list[int] = []
    i = FIRST_UID
    while len(out) < n:
        try:
            pwd.getpwuid(i)
        except KeyError:
            try:
                grp.getgrgid(i)
            except KeyError:
                if i not in running:
                    out.append(i)
        i += 1
    return out


def _directives(text: str, key: str) -> list[str]:
    """The values of every ``key=`` line of a unit."""
    return [ln.split("=", 1)[1] for ln in text.splitlines() if ln.startswith(f"{key}=")]


def _hidden(path: Path) -> tuple[Path, Path] | None:
    """(the first folder on the way to ``path`` that others may not enter, its child on the way),
    or None if a user of no group reaches ``path``."""
    path = path.resolve()
    for child in [*reversed(path.parents), path][1:]:
        if not child.parent.stat().st_mode & stat.S_IXOTH:
            return child.parent, child
    return None


def _as_user(uid: int, argv: list[str], stage: Path) -> list[str]:
    """``argv`` run the way systemd runs a unit's process as its transient user ``uid`` (gid the
    same, no groups, no capabilities, no new privileges). When the interpreter lies in a folder
    others may not enter (a pyenv under ``/root``, 0700), the command runs in a mount namespace of
    its own in which that folder is an empty tmpfs showing only the interpreter's folder (so
    nothing else of it, and nothing of the deployment, becomes readable)."""
    user = [
        "setpriv",
        f"--reuid={uid}",
        f"--regid={uid}",
        "--clear-groups",
        "--no-new-privs",
        "--bounding-set=-all",
        "--",
    ]
    script = []
    for n, p in enumerate(dict.fromkeys(Path(x).resolve() for x in (sys.base_prefix, sys.prefix, ROOT))):
        blocked = _hidden(p)
        if blocked is None:
            continue
        top, child = blocked
        assert _hidden(child) is None or _hidden(child) == blocked, f"{p}: more than one closed folder on the way"
        st = stage / f"stage{n}"
        st.mkdir(mode=0o700, exist_ok=True)  # a mount point, in each process's own namespace
        script += [
            f"mount --bind {shlex.quote(str(child))} {shlex.quote(str(st))}",
            f"mount -t tmpfs -o mode=0755,size=1m tmpfs {shlex.quote(str(top))}",
            f"mkdir {shlex.quote(str(child))}",
            f"mount --bind {shlex.quote(str(st))} {shlex.quote(str(child))}",
        ]
    if not script:
        return [*user, *argv]
    shell = "set -e; " + "; ".join(script) + '; exec "$@"'
    return ["unshare", "--mount", "--propagation", "private", "--", "sh", "-c", shell, "sh", *user, *argv]


def _probe(uid: int, paths: list[Path], stage: Path) -> dict[str, str]:
    """What ``uid`` gets opening each of ``paths`` (folders: listing them): ``read`` or the error."""
    r = subprocess.run(
        _as_user(uid, [sys.executable, "-I", "-c", _PROBE, *map(str, paths)], stage),
        capture_output=True,
        text=True,
        env=_BASE_ENV,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    out: dict[str, str] = json.loads(r.stdout)
    return out


def _install_credentials(text: str, folder: Path, uid: int) -> list[str]:
    """What systemd does with the unit's ``LoadCredential=`` lines: each file copied, as root,
    under its name into ``folder``, which only ``uid`` reads (0500, files 0400). Returns the names."""
    folder.mkdir(mode=0o700)
    names = []
    for value in _directives(text, "LoadCredential"):
        name, _, src = value.partition(":")
        shutil.copyfile(src, folder / name)
        os.chown(folder / name, uid, uid)
        os.chmod(folder / name, 0o400)
        names.append(name)
    os.chown(folder, uid, uid)
    os.chmod(folder, 0o500)
    return names


def _unit_process(text: str, uid: int, creds: Path, state: Path, stage: Path, log: Path) -> subprocess.Popen[bytes]:
    """Start the unit's ``ExecStart`` as ``uid``, in its ``WorkingDirectory``, with its
    ``Environment`` and ``$CREDENTIALS_DIRECTORY`` (its ``--state-dir`` moved to ``state``)."""
    (exec_start,) = _directives(text, "ExecStart")
    argv = shlex.split(exec_start)
    if "--state-dir" in argv:
        argv[argv.index("--state-dir") + 1] = str(state)
    env = dict(_BASE_ENV)
    for line in _directives(text, "Environment"):
        env.update(kv.partition("=")[::2] for kv in shlex.split(line))
    env["CREDENTIALS_DIRECTORY"] = str(creds)
    (cwd,) = _directives(text, "WorkingDirectory")
    with open(log, "wb") as err:
        return subprocess.Popen(
            _as_user(uid, argv, stage),
            cwd=cwd,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=err,
            stderr=err,
            umask=0o077,  # the units' UMask=
        )


def _said(log: Path, text: str) -> bool:
    """Whether a process's log has ``text``."""
    return text in log.read_text(errors="replace")


def _uid_of(pid: int) -> int:
    """The real uid of process ``pid``."""
    line = next(ln for ln in Path(f"/proc/{pid}/status").read_text().splitlines() if ln.startswith("Uid:"))
    return int(line.split()[1])


def _wait_alive(deploy: LoadedDeploy, name: str, procs: list[subprocess.Popen[bytes]], timeout: float) -> set[str]:
    """The services whose liveliness token an observer session (the ``observer`` identity of the
    certs folder, as ``leadthrough status``) sees through the router, once ``name`` is among them
    (or the time is up, or a process ended)."""
    keys = Keys(load_robot(deploy.robot_path).name)
    seen: set[str] = set()
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and all(p.poll() is None for p in procs):
        try:
            with zenoh.open(session_config(deploy, "local", mode="client")) as s:
                while time.monotonic() < deadline and all(p.poll() is None for p in procs):
                    seen = live_on(s, keys)
                    if name in seen:
                        return seen
                    time.sleep(0.3)
        except zenoh.ZError:  # the router is not listening yet
            time.sleep(0.3)
    return seen


def test_units_run_as_their_own_users_with_only_their_own_credentials() -> None:
    """Issue 24, finding 7 ("one user reads every key"): what systemd does for two units of the
    single host, done here by hand with real processes. The certificates are made by
    ``leadthrough certs`` (CA offline, certs folder 0700 root); each unit's ``LoadCredential=``
    files go into a folder of its own user (a uid of its own, as ``DynamicUser=``), and the
    router and supervisor run the units' ``ExecStart`` as those users with
    ``$CREDENTIALS_DIRECTORY``. The supervisor connects through the router (an observer sees its
    liveliness token), yet neither user reads the certs folder, the other's key or the other's
    credentials. A process that ignored ``$CREDENTIALS_DIRECTORY`` would look in the certs folder,
    could not, and would not start."""
    if os.geteuid() != 0:
        pytest.skip("needs root: to chown the credentials and run processes as other users, as systemd does")
    if shutil.which("setpriv") is None:
        pytest.skip("no setpriv (util-linux) to run a process as another user")
    hidden = [p for p in (sys.base_prefix, sys.prefix, ROOT) if _hidden(Path(p))]
    if hidden and shutil.which("unshare") is None:
        pytest.skip(f"{hidden[0]} is closed to other users and there is no unshare to open just it")
    router_uid, sup_uid = _unused_ids(2)
    # a folder other users may enter (pytest's own tmp folder is 0700 root): the deploy file is theirs to read
    base = Path(tempfile.mkdtemp(prefix="leadthrough-units-"))
    procs: list[subprocess.Popen[bytes]] = []
    try:
        os.chmod(base, 0o755)
        stage = base / "stage"
        stage.mkdir(mode=0o700)
        dep = isolated_deploy(
            DEPLOY_DIR / "single-host.yaml", base, overrides={"security": {"certs": "certs", "create": False}}
        )
        exe = str(Path(sys.executable).with_name("leadthrough"))
        made = subprocess.run(
            [exe, "certs", str(dep), "--ca", str(base / "offline-ca")], capture_output=True, text=True
        )
        assert made.returncode == 0, made.stderr
        deploy = load_deploy(dep)
        certs = deploy.certs_dir
        assert certs.parent == base and not (base / "certs-ca").exists()
        for folder in (certs, security.host_dir(certs, "local"), base / "offline-ca"):
            st = folder.stat()
            assert (st.st_uid, stat.S_IMODE(st.st_mode)) == (0, 0o700), folder

        files = units(deploy, "local")
        router_text = files["leadthrough-fum_scara-local-router.service"]
        sup_text = files["leadthrough-fum_scara-supervisor.service"]
        for text in (router_text, sup_text):
            assert "DynamicUser=yes" in text.splitlines()
            assert _directives(text, "Environment")[0].endswith(f"PYTHONPATH={ROOT}")
        router_creds, sup_creds = base / "creds-router", base / "creds-supervisor"
        assert sorted(_install_credentials(router_text, router_creds, router_uid)) == sorted(
            ["ca.pem", "router-local.pem", "router-local.key", security.DENY_FILE]
        )
        assert sorted(_install_credentials(sup_text, sup_creds, sup_uid)) == sorted(
            ["ca.pem", "supervisor.pem", "supervisor.key", security.DENY_FILE]
        )
        state = base / "state-supervisor"
        state.mkdir(mode=0o700)
        os.chown(state, sup_uid, sup_uid)

        router = _unit_process(router_text, router_uid, router_creds, base / "unused", stage, base / "router.log")
        procs.append(router)
        # After= the router: the service starts once the router listens (ended, or up within a minute)
        deadline = time.monotonic() + 60.0
        while router.poll() is None and time.monotonic() < deadline and not _said(base / "router.log", "listening on"):
            time.sleep(0.1)
        sup = _unit_process(sup_text, sup_uid, sup_creds, state, stage, base / "supervisor.log")
        procs.append(sup)
        live = _wait_alive(deploy, "supervisor", procs, 90.0)

        def logs() -> str:
            return "".join(
                f"\n--- {n}:\n{(base / n).read_text(errors='replace')}" for n in ("router.log", "supervisor.log")
            )

        assert "supervisor" in live, f"the observer saw {sorted(live)} (exit codes {[p.poll() for p in procs]}){logs()}"
        assert router.poll() is None and sup.poll() is None, logs()
        assert (_uid_of(router.pid), _uid_of(sup.pid)) == (router_uid, sup_uid)  # each its own user, still
        assert _said(base / "router.log", "listening on"), logs()

        every_key = sorted(certs.rglob("*.key"))
        assert security.host_dir(certs, "local") / "router-local.key" in every_key
        own_key = sup_creds / "supervisor.key"
        seen = _probe(
            sup_uid,
            [
                own_key,
                *every_key,
                certs,
                security.host_dir(certs, "local"),
                router_creds,
                router_creds / "router-local.key",
                base / "offline-ca" / "ca.key",
            ],
            stage,
        )
        assert seen.pop(str(own_key)) == "read", seen  # the probe reads what its user may
        assert set(seen.values()) == {"PermissionError"}, seen
        seen = _probe(
            router_uid, [router_creds / "router-local.key", certs, sup_creds, sup_creds / "supervisor.key"], stage
        )
        assert seen.pop(str(router_creds / "router-local.key")) == "read", seen
        assert set(seen.values()) == {"PermissionError"}, seen
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in reversed(procs):
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
        shutil.rmtree(base, ignore_errors=True)


def test_a_folder_closed_to_others_is_found_on_the_way() -> None:
    import tempfile

    from leadthrough.systemd import closed_to_others

    with tempfile.TemporaryDirectory(dir="/tmp") as tmp:  # /tmp itself is open to all (pytest's is 0700)
        base = Path(tmp)
        base.chmod(0o755)
        shut = base / "home"
        (shut / "venv").mkdir(parents=True)
        shut.chmod(0o700)
        assert closed_to_others([shut / "venv" / "python"]) == shut
        shut.chmod(0o711)
        assert closed_to_others([shut / "venv" / "python"]) is None
