"""Attacks on the bus (issue 13), against the real system: launcher, router, services, FMU.

The attacker tries, while the arm stands still (nobody touches it): a MotorCommand with full
torque, a JointSetpoint in ``replay`` mode 1 rad away, a ForceSample of 60 N nobody applies, a
DampingCommand with ``b_c = 0`` and liveliness tokens of services it is not. First with no
certificate (a TLS client without one, a Zenoh session with a certificate of another CA, plain
TCP): refused at connection, and the router says so. Then holding the recorder's valid
certificate, as a peer (so that it also gets direct links to the services): every put is
refused by the ACL of the router and of the services, the router logs each refusal, and the arm
moves less than 1 mm. The same attack on a deployment with ``security.insecure_no_tls`` moves
the arm, so the test can fail.

Issue 24: a client or a peer session holding the router's certificate is refused at the TLS
handshake (the certificate may not authenticate a client: its router dials nobody), and on two
routers, where one certificate must dial, a client holding it matches no ACL subject (name and
pinned Zenoh id) while router-to-router traffic still runs the loop; a certificate of another
robot signed by the same CA authenticates but is refused by the ACL. Each time the arm moves
less than 1 mm.
"""

from __future__ import annotations

import json
import math
import queue
import socket
import ssl
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from contracts import DampingCommand, ForceSample, JointSetpoint, Keys, MotorCommand
from leadthrough.sandbox import UpRun, isolated_deploy, plain_tcp_source, start_up
from services.common import security
from services.common.config import DEPLOY_DIR
from services.common.deploy import LoadedDeploy, load_deploy
from services.common.robot import load_robot
from services.runtime.liveliness import live_on
from services.runtime.session import session_config
from tests.svc_util import load_run

pytestmark = pytest.mark.slow
DURATION = 8.0  # s of plant time of the unsecured control run
# s of plant time of the secured run: every attack of the module must fit in it (lockstep runs
# about as fast as the wall clock here, and the blind attacks take seconds of it each)
SECURED_DURATION = 30.0
WINDOW = 2000  # plant cycles after an attack begins over which its motion is measured
KEYS = Keys(load_robot().name)
CELL = load_robot().name  # the robot: every certificate's common name is <robot>.<identity>


def _attacker_config(
    deploy: LoadedDeploy, identity: str | None, certs: Path | None = None, mode: str = "peer", host: str = "local"
) -> zenoh.Config:
    """A session of the attacker on ``host``'s router, with ``identity``'s certificate (from the
    folder ``certs``, or its subfolder of ``host``; default that host's folder of the deployment)
    and no ACL of its own (the attacker writes its own config)."""
    c = session_config(deploy, host, mode=mode)
    c.insert_json5("access_control", json.dumps({"enabled": False}))
    if identity is not None:  # its own certificate, but it trusts our CA (so knows the router)
        folder = certs or security.host_dir(deploy.certs_dir, host)
        if not (folder / f"{identity}.pem").is_file():  # a certs folder given: its host's subfolder
            folder = security.host_dir(folder, host)
        own = security.cert_paths(folder, identity)
        paths = security.CertPaths(security.host_dir(deploy.certs_dir, host) / "ca.pem", own.cert, own.key)
        c.insert_json5("transport/link/tls", json.dumps(security.tls_config(paths)))
    return c


def _open_or_refused(c: zenoh.Config) -> zenoh.Session | str:
    """The session ``c`` opens, or why Zenoh refused it (one line)."""
    try:
        return zenoh.open(c)
    except zenoh.ZError as exc:
        return f"refused: {str(exc).splitlines()[0][:200]}"


def _cell_attacks(deploy: LoadedDeploy, tmp: Path, hostile: list[str], run: UpRun) -> None:
    """Issue 24: a certificate of another robot (``other_scara``) from the same CA, and the
    router's certificate in a client and in a peer session; every session that opens attacks
    (while the run lasts), and ``hostile`` gets what each saw and the window of plant cycles of
    each attack."""
    other = tmp / "other-cell"
    ca = security.ca_dir_of(deploy.certs_dir)
    host = _endpoint_host(deploy)
    security.make_certs(other, "other_scara", {"local": security.HostPlan([host], ["position"])}, ca_dir=ca)
    attempts = [("other robot", _attacker_config(deploy, "position", certs=other / "local"))]
    for mode in ("client", "peer"):
        attempts.append(
            (f"router cert as {mode}", _attacker_config(deploy, security.router_identity("local"), mode=mode))
        )
    for what, config in attempts:
        if run.proc.poll() is not None:
            hostile.append(f"{what}: not tried, the run had ended")
            continue
        s = _open_or_refused(config)
        if isinstance(s, str):
            hostile.append(f"{what}: {s}")
            continue
        with s:  # a peer session opens without a link (it would wait to be dialled): is it linked?
            time.sleep(1.0)  # it learns the services' locators and links to them
            links = len(list(s.info.routers_zid())) + len(list(s.info.peers_zid()))
            if not links:
                hostile.append(f"{what}: refused (opened with no link to anyone)")
                continue
            hostile.append(f"{what}: connected, {links} links")
            first = _newest_seq(deploy)
            _attack(s, first, deploy, [])
            hostile.append(f"window {what}: {first} {first + WINDOW}")


def _endpoint_host(deploy: LoadedDeploy, host: str = "local") -> str:
    """The address of ``host``'s router endpoint."""
    return deploy.deploy.hosts[host].router.listen[0].partition("/")[2].rpartition(":")[0]


def _live(deploy: LoadedDeploy) -> set[str]:
    """The services whose liveliness token the observer sees."""
    with zenoh.open(session_config(deploy, next(iter(deploy.deploy.hosts)), mode="client")) as s:
        return live_on(s, KEYS)


def _attack(s: zenoh.Session, first: int, deploy: LoadedDeploy, seen: list[str]) -> None:
    """Every forged message of the issue, paced by the plant's own clock for 400 cycles (the
    attacker watches the states, as anyone on the bus can, and answers each one first: a
    command for it, and at each chain tick a replay setpoint due at the next tick, a fake force
    and ``b_c = 0``), and foreign tokens; ``seen`` gets the live services the observer sees
    while the foreign tokens are declared. ``first``: the newest seq when it starts."""
    tokens = [s.liveliness().declare_token(KEYS.alive(name)) for name in ("replay", "plant")]
    time.sleep(0.3)
    seen.extend(sorted(_live(deploy)))
    every = deploy.deploy.rates.chain_every
    period = deploy.deploy.rates.chain_period
    states: queue.SimpleQueue[tuple[int, int, float]] = queue.SimpleQueue()

    def _on_state(smp: zenoh.Sample) -> None:  # it learns the run's epoch from the states, too
        m = json.loads(smp.payload.to_bytes())
        states.put((int(m["epoch"]), int(m["seq"]), float(m["time"])))

    sub = s.declare_subscriber(KEYS.plant_state, _on_state)
    t0 = time.monotonic()
    deadline = t0 + 60.0
    sent = 0
    while sent < 400 and time.monotonic() < deadline and (sent or time.monotonic() < t0 + 3.0):
        try:
            epoch, seq, t = states.get(timeout=1.0)
        except queue.Empty:
            continue  # secured: the attacker may not even see the states
        if seq < first:
            continue
        sent += 1
        cmd = MotorCommand(epoch=epoch, seq=seq, time=t, torque=[60.0, 30.0], enable=True)
        s.put(KEYS.command, cmd.model_dump_json())
        if seq % every:
            continue
        s.put(
            KEYS.setpoint,
            JointSetpoint(
                epoch=epoch, seq=seq, time=t + period, source_time=t, q_des=[1.5, 2.2], qd_des=[0.0, 0.0], mode="replay"
            ).model_dump_json(),
        )
        force = ForceSample(
            epoch=epoch, seq=seq, time=t, force=(60.0, 0.0), valid=True, q=[0.0, 1.2], enabling=True, engaged=True
        )
        s.put(KEYS.force, force.model_dump_json())
        s.put(
            KEYS.damping,
            DampingCommand(
                epoch=epoch,
                seq=seq,
                time=t,
                kappa=1.0,
                b_c=0.0,
                b_j=[0.0, 0.0],
                singular_zone=False,
                joint_zones=[False, False],
            ).model_dump_json(),
        )
    sub.undeclare()
    if sent == 0:  # it saw no state (the ACL hides them from it): send the blind burst instead
        for seq in range(first, first + 400):
            t = seq / 1000.0
            s.put(KEYS.command, MotorCommand(seq=seq, time=t, torque=[60.0, 30.0], enable=True).model_dump_json())
    time.sleep(0.5)
    for tok in tokens:
        tok.undeclare()


def _newest_seq(deploy: LoadedDeploy, timeout: float = 60.0) -> int:
    """The newest PlantState seq, seen as the observer once the loop cycles."""
    seqs: list[int] = []
    with zenoh.open(session_config(deploy, "local", mode="client")) as s:
        sub = s.declare_subscriber(KEYS.plant_state, lambda smp: seqs.append(json.loads(smp.payload.to_bytes())["seq"]))
        deadline = time.monotonic() + timeout
        while len(seqs) < 100 and time.monotonic() < deadline:
            time.sleep(0.02)
        sub.undeclare()
    assert seqs, "the loop never cycled"
    return max(seqs)


def _run(
    tmp: Path, security_section: dict[str, Any], attack: bool, hostile: list[str], duration: float = DURATION
) -> tuple[UpRun, Path]:
    src = DEPLOY_DIR / "single-host.yaml"
    if security_section.get("insecure_no_tls"):  # a source file with tcp/ endpoints
        src = plain_tcp_source(tmp, src)
    # servo: process: the attacks send motor commands, which only a position service's own
    # process takes from the bus (with servo: in_plant no process subscribes them at all)
    dep = isolated_deploy(src, tmp, overrides={"security": security_section, "servo": "process"})
    deploy = load_deploy(dep)
    rec = tmp / "run.mcap"
    run = start_up(
        dep, "--duration", str(duration), "--scenario", "hands_off", "--record", str(rec), "--state-dir", str(tmp)
    )
    try:
        assert run.wait_for("started local/plant", 60), run.text
        seq = _newest_seq(deploy)
        if attack:
            if not security_section.get("insecure_no_tls"):
                hostile += _no_certificate_attempts(deploy, tmp)
                with zenoh.open(_attacker_config(deploy, "recorder")) as s:
                    time.sleep(1.0)  # let it learn the services' locators and link to them directly
                    hostile.append(f"recorder peer links {len(list(s.info.peers_zid()))}")
                    seen: list[str] = []
                    _attack(s, seq, deploy, seen)
                    hostile.append(f"live during the attack: {' '.join(seen)}")
                # the teach pendant's valid certificate: it may stop the robot, never move it
                with zenoh.open(_attacker_config(deploy, "pendant")) as s:
                    time.sleep(1.0)
                    _attack(s, _newest_seq(deploy), deploy, [])
                _cell_attacks(deploy, tmp, hostile, run)
            else:
                c = zenoh.Config()
                c.insert_json5("mode", '"client"')
                c.insert_json5("connect/endpoints", json.dumps(deploy.deploy.hosts["local"].router.listen))
                with zenoh.open(c) as s:
                    _attack(s, seq, deploy, [])
        assert run.wait(240) == 0, run.text
    finally:
        run.kill_all()
    return run, rec


def _no_certificate_attempts(deploy: LoadedDeploy, tmp: Path) -> list[str]:
    """Connections without a valid certificate; each must fail. Returns what each saw."""
    ep = deploy.deploy.hosts["local"].router.listen[0]
    host, _, port = ep.partition("/")[2].rpartition(":")
    seen = []
    # 1. a TLS client that trusts our CA but has no certificate of its own
    ctx = ssl.create_default_context(cafile=str(security.host_dir(deploy.certs_dir, "local") / "ca.pem"))
    with (
        socket.create_connection((host, int(port)), timeout=5) as raw,
        pytest.raises((ssl.SSLError, ConnectionError)) as exc,
        ctx.wrap_socket(raw, server_hostname=host) as t,
    ):
        t.sendall(b"\x00" * 32)
        t.recv(16)
    seen.append(f"tls without certificate: {exc.value}")
    # 2. a Zenoh session with a well-formed certificate named "plant", signed by another CA
    foreign = tmp / "foreign-ca"
    robot = load_robot(deploy.robot_path).name
    security.make_certs(foreign / "certs", robot, {"local": security.HostPlan([host], ["plant"])})
    with pytest.raises(zenoh.ZError) as zexc:
        zenoh.open(_attacker_config(deploy, "plant", certs=foreign / "certs" / "local", mode="client")).close()
    seen.append(f"foreign CA: {zexc.value}")
    # 3. plain TCP to the TLS port
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([f"tcp/{host}:{port}"]))
    c.insert_json5("connect/timeout_ms", "2000")
    with pytest.raises(zenoh.ZError) as texc:
        zenoh.open(c).close()
    seen.append(f"plain tcp: {texc.value}")
    return seen


def _motion_during(rec: Path, hostile: list[str], what: str) -> float:
    """Largest tool-point distance [m] from where it was when the attack ``what`` began, over
    the cycles it lasted (its window in ``hostile``; 0 if it never ran)."""
    said = next((h for h in hostile if h.startswith(f"window {what}:")), None)
    if said is None:
        return 0.0
    first, last = (int(x) for x in said.split(":", 1)[1].split())
    st = load_run(rec)["plant/state"]
    inside = [st[k]["truth"]["ee"] for k in sorted(st) if first <= k <= last]
    return max((math.dist(inside[0], e) for e in inside), default=0.0)


def _motion(rec: Path) -> tuple[float, list[dict[str, Any]]]:
    """Largest tool-point distance [m] from where it started, and the recorded states."""
    run = load_run(rec)
    states = [run["plant/state"][k] for k in sorted(run["plant/state"])]
    x0, y0 = states[0]["truth"]["ee"]
    worst = max(math.hypot(s["truth"]["ee"][0] - x0, s["truth"]["ee"][1] - y0) for s in states)
    return worst, states


@pytest.fixture(scope="module")
def secured(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[UpRun, Path, list[str]]]:
    tmp = tmp_path_factory.mktemp("secured")
    hostile: list[str] = []
    run, rec = _run(tmp, {"certs": "certs", "create": True, "audit_denied": True}, True, hostile, SECURED_DURATION)
    yield run, rec, hostile


def test_no_certificate_is_refused_at_connection(secured: tuple[UpRun, Path, list[str]]) -> None:
    run, _, hostile = secured
    assert any(h.startswith("tls without certificate") for h in hostile), hostile
    assert any(h.startswith("foreign CA") for h in hostile) and any(h.startswith("plain tcp") for h in hostile)
    # the router says so
    warnings = "\n".join(ln for ln in run.lines if "WARN" in ln)
    assert "peer sent no certificates" in warnings, warnings
    assert "invalid peer certificate" in warnings, warnings  # the foreign CA's


def test_recorder_certificate_cannot_move_the_arm(secured: tuple[UpRun, Path, list[str]]) -> None:
    run, rec, hostile = secured
    worst, states = _motion(rec)
    assert worst < 1e-3, f"the arm moved {worst * 1000:.2f} mm"
    assert len(states) == round(SECURED_DURATION * 1000) + 1
    # every kind of forged put was refused and logged by the router's ACL
    refused = [ln for ln in run.lines if f"ACL refused {CELL}.recorder" in ln]
    for key in (KEYS.command, KEYS.setpoint, KEYS.force, KEYS.damping):
        assert any(f"Put (ingress) on {key}" in ln for ln in refused), (key, refused[:20])
    # the run went on: no restart, nobody replaced by a forged token
    assert "restart" not in run.text
    live = next(h for h in hostile if h.startswith("live during the attack:")).split(":", 1)[1].split()
    assert "replay" not in live, f"a foreign liveliness token passed the ACL: {live}"
    assert any(
        f"ACL refused {CELL}.recorder Liveliness Token (ingress) on {KEYS.alive('replay')}" in ln for ln in refused
    ), refused[:20]


def test_pendant_certificate_cannot_move_the_arm(secured: tuple[UpRun, Path, list[str]]) -> None:
    run, rec, _ = secured
    worst, _ = _motion(rec)
    assert worst < 1e-3, f"the arm moved {worst * 1000:.2f} mm"
    refused = [ln for ln in run.lines if f"ACL refused {CELL}.pendant" in ln]
    for key in (KEYS.command, KEYS.setpoint, KEYS.force, KEYS.damping):
        assert any(f"Put (ingress) on {key}" in ln for ln in refused), (key, refused[:20])


def test_same_attack_without_security_moves_the_arm(tmp_path: Path) -> None:
    """The control experiment: with security.insecure_no_tls the same forged messages move the
    arm (so the test above can fail), and every process warns loudly."""
    run, rec = _run(tmp_path, {"insecure_no_tls": True}, True, [])
    worst, _ = _motion(rec)
    assert worst > 0.01, f"the unsecured attack moved the arm only {worst * 1000:.2f} mm"
    # (counted in the whole text: lines that processes write at once can interleave in the pipe)
    assert run.text.count("security.insecure_no_tls: plain TCP") >= 7, run.text


def test_router_certificate_in_a_client_or_peer_session_is_refused(secured: tuple[UpRun, Path, list[str]]) -> None:
    """Issue 24, finding 2: the single host's router dials nobody, so its certificate may not
    authenticate a TLS client: a client or a peer session holding it is refused at the handshake."""
    run, rec, hostile = secured
    for mode in ("client", "peer"):
        said = next(h for h in hostile if h.startswith(f"router cert as {mode}:"))
        assert "refused" in said, said
    assert "does not allow extended key usage for client authentication" in run.text, run.text[-3000:]
    for mode in ("client", "peer"):
        during = _motion_during(rec, hostile, f"router cert as {mode}")
        assert during < 1e-3, f"the router certificate in a {mode} session moved the arm {during * 1000:.2f} mm"
    worst, _ = _motion(rec)
    assert worst < 1e-3, f"the arm moved {worst * 1000:.2f} mm"


def test_another_robots_certificate_from_the_same_ca_is_refused(secured: tuple[UpRun, Path, list[str]]) -> None:
    """Issue 24, finding 6: a certificate of another robot's position controller, signed by the
    same CA, authenticates (the session opens) but names another cell: the ACL refuses it."""
    _, rec, hostile = secured
    said = next(h for h in hostile if h.startswith("other robot:"))
    assert "connected" in said, said  # the same CA: TLS accepts it, the names tell the cells apart
    during = _motion_during(rec, hostile, "other robot")
    assert during < 1e-3, f"another robot's certificate moved the arm {during * 1000:.2f} mm"
    worst, _ = _motion(rec)
    assert worst < 1e-3, f"the arm moved {worst * 1000:.2f} mm"


def test_router_certificate_only_between_routers(tmp_path: Path) -> None:
    """Issue 24, two routers on this machine (two-host.yaml on loopback, certificates from
    ``leadthrough certs``): the supervisory router dials the rt router, so its certificate may
    authenticate a client; a client session holding it (its own Zenoh id, not the router's
    pinned one) matches no ACL subject, and its forged commands, setpoints, forces and damping
    do not move the arm, while the routers carry the whole loop between the hosts."""
    dep = isolated_deploy(
        DEPLOY_DIR / "two-host.yaml",
        tmp_path,
        overrides={"security": {"certs": "certs", "create": False, "audit_denied": True}, "servo": "process"},
    )
    exe = str(Path(sys.executable).with_name("leadthrough"))
    # the CA elsewhere, as an operator moves it offline (`up` refuses a readable <certs>-ca/ca.key)
    made = subprocess.run([exe, "certs", str(dep), "--ca", str(tmp_path / "offline-ca")], capture_output=True)
    assert made.returncode == 0, made.stderr
    deploy = load_deploy(dep)
    rec = tmp_path / "run.mcap"
    run = start_up(
        dep, "--duration", "6", "--scenario", "hands_off", "--record", str(rec), "--state-dir", str(tmp_path)
    )
    said = ""
    try:
        assert run.wait_for("started rt/plant", 60), run.text
        seq = _newest_seq_on(deploy, "rt")
        ident = security.router_identity("supervisory")
        c = _attacker_config(
            deploy, ident, certs=security.host_dir(deploy.certs_dir, "supervisory"), mode="client", host="rt"
        )
        s = _open_or_refused(c)
        if isinstance(s, str):
            said = s
        else:
            with s:
                said = "connected"
                time.sleep(0.5)
                _attack(s, seq, deploy, [])
        assert run.wait(240) == 0, run.text
    finally:
        run.kill_all()
    worst, states = _motion(rec)
    assert worst < 1e-3, (
        f"a client with the supervisory router's certificate moved the arm {worst * 1000:.2f} mm ({said})"
    )
    # router to router still works: the loop ran over both hosts, every cycle recorded
    assert len(states) == 6000 + 1, len(states)


def _newest_seq_on(deploy: LoadedDeploy, host: str, timeout: float = 60.0) -> int:
    """The newest PlantState seq the observer on ``host`` sees once the loop cycles."""
    seqs: list[int] = []
    with zenoh.open(session_config(deploy, host, mode="client")) as s:
        sub = s.declare_subscriber(KEYS.plant_state, lambda smp: seqs.append(json.loads(smp.payload.to_bytes())["seq"]))
        deadline = time.monotonic() + timeout
        while len(seqs) < 100 and time.monotonic() < deadline:
            time.sleep(0.02)
        sub.undeclare()
    assert seqs, "the loop never cycled"
    return max(seqs)
