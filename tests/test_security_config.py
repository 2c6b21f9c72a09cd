"""The security configuration without processes: the ACL generator, the certificates, the deploy
model's endpoint rule and the router's audit filter (on Zenoh 1.10's own log lines)."""

from __future__ import annotations

import datetime
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from cryptography import x509
from cryptography.hazmat.primitives import serialization
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from contracts.graph import SERVICES, TOPICS, publication_keys
from leadthrough.sandbox import isolated_deploy
from services.common import security
from services.common.config import DEPLOY_DIR, ConfigError
from services.common.deploy import load_deploy
from services.runtime.acl_log import AuditFilter

ROOT = "leadthrough/fum_scara"


def _rules(acl: dict[str, object], subject: str) -> list[dict[str, object]]:
    policies = acl["policies"]
    rules = acl["rules"]
    assert isinstance(policies, list) and isinstance(rules, list)
    ids = next(p["rules"] for p in policies if p["subjects"] == [subject])
    return [r for r in rules if r["id"] in ids]


def test_each_service_may_put_only_what_it_publishes() -> None:
    acl = security.acl(ROOT, ["rt", "supervisory"])
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    for s in SERVICES:
        puts = {
            k
            for r in _rules(acl, s)
            if "put" in r["messages"] and r["flows"] == ["ingress"]  # type: ignore[operator]
            for k in r["key_exprs"]  # type: ignore[attr-defined]
        }
        assert puts == {f"{ROOT}/{k}" for k in publication_keys(s)}, s
        tokens = [r for r in _rules(acl, s) if r["messages"] == ["liveliness_token"]]
        assert [t["key_exprs"] for t in tokens] == [[f"{ROOT}/alive/{s}"]], s
    # nobody but the position controller may command the motors, nobody but the sensor fake a force
    for key, only in (("position/command", "position"), ("sensor/force", "sensor"), ("setpoint", None)):
        writers = {t.publishers for t in TOPICS if t.key == key}
        assert writers == {(only,)} if only else writers == {("impedance", "replay")}
    assert f"{ROOT}/**" in next(r for r in _rules(acl, "recorder") if r["id"] == "recorder-sub")["key_exprs"]  # type: ignore[operator]
    # subjects are the cell's names; each router only with its own pinned Zenoh id
    subjects = {sub["id"]: sub for sub in acl["subjects"]}
    assert subjects["plant"]["cert_common_names"] == ["fum_scara.plant"]
    assert subjects["observer"]["cert_common_names"] == ["fum_scara.observer"]
    for h in ("rt", "supervisory"):
        r = subjects[f"router-{h}"]
        assert r["cert_common_names"] == [f"fum_scara.router-{h}"], r
        assert r["zids"] == [security.router_zid("fum_scara", h)], r
    assert security.router_zid("fum_scara", "rt") != security.router_zid("other_scara", "rt")
    router_policy = next(p for p in acl["policies"] if "router-all" in p["rules"])
    assert router_policy["subjects"] == ["router-rt", "router-supervisory"]


def _two_hosts() -> dict[str, security.HostPlan]:
    return {
        "rt": security.HostPlan(["10.0.0.1"], ["router-rt", "plant", "position", "observer"]),
        "supervisory": security.HostPlan(["10.0.0.2"], ["router-supervisory", "impedance", "observer"], True),
    }


def _cn(cert: x509.Certificate) -> str:
    return str(cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value)


def test_the_ca_has_its_own_folder_and_each_host_only_its_own_identities(tmp_path: Path) -> None:
    certs = tmp_path / "certs"
    security.make_certs(certs, "fum_scara", _two_hosts())
    ca_dir = security.ca_dir_of(certs)
    assert sorted(p.name for p in ca_dir.iterdir()) == ["ca.key", "ca.pem", "issued.txt"]
    assert not list(certs.rglob("ca.key"))
    # the CA in its default folder beside the certs is on this machine: `up` and routers see it
    assert security.readable_ca_keys(certs) == [ca_dir / "ca.key"]
    assert sorted(p.name for p in certs.iterdir()) == ["rt", "supervisory"]
    rt = sorted(p.name for p in (certs / "rt").iterdir())
    assert rt == sorted(
        ["ca.pem", "denied.txt", *(f"{i}.{e}" for i in _two_hosts()["rt"].identities for e in ("pem", "key"))]
    )
    for d in (ca_dir, certs, certs / "rt", certs / "supervisory"):
        assert d.stat().st_mode & 0o777 == 0o700, d
    for k in (*certs.rglob("*.key"), ca_dir / "ca.key"):
        assert k.stat().st_mode & 0o777 == 0o600, k
    ca = x509.load_pem_x509_certificate((ca_dir / "ca.pem").read_bytes())
    for host, hp in _two_hosts().items():
        for ident in hp.identities:
            p = security.cert_paths(certs / host, ident)
            cert = x509.load_pem_x509_certificate(p.cert.read_bytes())
            assert _cn(cert) == f"fum_scara.{ident}"  # cell-bound: the robot, then the identity
            cert.verify_directly_issued_by(ca)
            left = cert.not_valid_after_utc - datetime.datetime.now(datetime.UTC)
            assert left <= datetime.timedelta(days=90), left  # default validity <= 90 days
            san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
            assert [str(a) for a in san.get_values_for_type(x509.IPAddress)] == hp.addresses
            usage = set(cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value)
            client = ExtendedKeyUsageOID.CLIENT_AUTH in usage
            # a router certificate authenticates a client only if its router dials other routers
            assert client == (ident != f"router-{host}" or hp.router_dials), (host, ident)
    # made again: nothing replaced, nothing denied
    before = (certs / "rt" / "plant.pem").read_bytes()
    security.make_certs(certs, "fum_scara", _two_hosts())
    assert (certs / "rt" / "plant.pem").read_bytes() == before
    assert security.denied_serials(certs / "rt" / "denied.txt") == set()


def test_renew_replaces_every_certificate_and_denies_the_old_serials(tmp_path: Path) -> None:
    certs = tmp_path / "certs"
    security.make_certs(certs, "fum_scara", _two_hosts(), days=30)
    old = x509.load_pem_x509_certificate((certs / "rt" / "plant.pem").read_bytes())
    ca = (certs / "rt" / "ca.pem").read_bytes()
    security.make_certs(certs, "fum_scara", _two_hosts(), renew=True)
    new = x509.load_pem_x509_certificate((certs / "rt" / "plant.pem").read_bytes())
    assert new.serial_number != old.serial_number and (certs / "rt" / "ca.pem").read_bytes() == ca
    for host in ("rt", "supervisory"):  # every host folder carries the deny list
        assert old.serial_number in security.denied_serials(certs / host / "denied.txt")
    paths = security.cert_paths(certs / "rt", "plant")
    assert security.check_own_certificate(paths, "fum_scara", "plant", certs / "rt" / "denied.txt") == new.serial_number
    # the replaced certificate, left on a host, is refused by its own session (one line)
    stale = tmp_path / "stale.pem"
    stale.write_bytes(old.public_bytes(serialization.Encoding.PEM))
    with pytest.raises(ValueError, match=f"serial {old.serial_number:X} is on the deny list"):
        security.check_own_certificate(
            security.CertPaths(paths.ca, stale, paths.key), "fum_scara", "plant", certs / "rt" / "denied.txt"
        )
    with pytest.raises(ValueError, match=r"not 'other_scara\.plant'"):
        security.check_own_certificate(paths, "other_scara", "plant", certs / "rt" / "denied.txt")
    # revoke by serial: only serials the CA issued
    impedance = x509.load_pem_x509_certificate((certs / "supervisory" / "impedance.pem").read_bytes())
    lines = security.revoke(security.ca_dir_of(certs), [impedance.serial_number])
    assert "fum_scara.impedance supervisory" in lines[0]
    with pytest.raises(ValueError, match="not issued by the CA"):
        security.revoke(security.ca_dir_of(certs), [12345])
    # a new CA: the old one's certificates are no longer trusted anywhere
    security.make_certs(certs, "fum_scara", _two_hosts(), new_ca=True)
    assert (certs / "rt" / "ca.pem").read_bytes() != ca


def test_key_files_are_not_written_through_a_planted_symlink(tmp_path: Path) -> None:
    certs = tmp_path / "certs"
    (certs / "rt").mkdir(parents=True)
    target = tmp_path / "elsewhere.txt"
    target.write_text("keep me")
    (certs / "rt" / "plant.key").symlink_to(target)
    security.make_certs(certs, "fum_scara", {"rt": security.HostPlan(["10.0.0.1"], ["plant"])})
    assert target.read_text() == "keep me"
    assert not (certs / "rt" / "plant.key").is_symlink()
    (tmp_path / "real").mkdir()
    (tmp_path / "linked").symlink_to(tmp_path / "real")
    with pytest.raises(ValueError, match="symbolic link"):
        security.make_certs(tmp_path / "linked", "fum_scara", {"rt": security.HostPlan(["10.0.0.1"], ["plant"])})
    with pytest.raises(ValueError, match="CA folder"):
        security.make_certs(certs, "fum_scara", {}, ca_dir=certs / "ca")


def test_a_ca_folder_this_process_cannot_enter_holds_no_readable_key(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A folder that cannot be entered (``PermissionError`` on ``stat``; the tests run as root, so
    simulated) holds no key this process can read: no exception, nothing found."""
    certs = tmp_path / "certs"
    security.make_certs(certs, "fum_scara", _two_hosts())
    is_file = Path.is_file

    def refused(p: Path) -> bool:
        if p.parent == security.ca_dir_of(certs):
            raise PermissionError(13, "Permission denied", str(p))
        return is_file(p)

    monkeypatch.setattr(Path, "is_file", refused)
    assert security.readable_ca_keys(certs) == []


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    exe = Path(sys.executable).with_name("leadthrough")
    return subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=60)


def _up_once(dep: Path, tmp_path: Path, tag: str) -> subprocess.CompletedProcess[str]:
    return _cli(
        "up",
        str(dep),
        "--duration",
        "0.5",
        "--state-dir",
        str(tmp_path / f"state-{tag}"),
        "--record",
        str(tmp_path / f"{tag}.mcap"),
    )


def _refused_for(r: subprocess.CompletedProcess[str], ca_key: Path) -> None:
    """``up`` refused in one line naming ``ca_key``, exit 1, before starting anything."""
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 1, r.stderr
    assert len(lines) == 1 and f"the CA key {ca_key} is readable" in lines[0], r.stderr
    assert "Traceback" not in r.stderr


def test_up_refuses_a_certs_folder_with_a_readable_ca_key(tmp_path: Path) -> None:
    """``leadthrough certs`` with the CA elsewhere, then a careless copy of the CA key into the
    certs folder: ``up`` refuses in one line, exit 1, before starting anything."""
    dep = isolated_deploy(
        DEPLOY_DIR / "single-host.yaml", tmp_path, overrides={"security": {"certs": "certs", "create": False}}
    )
    offline = tmp_path / "offline-ca"
    made = _cli("certs", str(dep), "--ca", str(offline))
    assert made.returncode == 0, made.stderr
    certs = load_deploy(dep).certs_dir
    assert not security.ca_dir_of(certs).exists() and security.readable_ca_keys(certs) == []
    host_folder = security.host_dir(certs, "local")
    shutil.copy(offline / "ca.key", host_folder / "ca.key")
    assert security.readable_ca_keys(certs) == [host_folder / "ca.key"]
    _refused_for(_up_once(dep, tmp_path, "copied"), host_folder / "ca.key")


def test_up_refuses_the_ca_in_its_default_folder_beside_the_certs(tmp_path: Path) -> None:
    """``leadthrough certs DEPLOY`` on the robot PC (the CA in ``<certs>-ca``, beside the certs
    folder), ``create: false``: ``up`` refuses in one line naming ``<certs>-ca/ca.key``; with
    the CA made elsewhere (``--ca``, as moved offline) ``up`` is not refused for a CA key."""
    dep = isolated_deploy(
        DEPLOY_DIR / "single-host.yaml", tmp_path, overrides={"security": {"certs": "certs", "create": False}}
    )
    made = _cli("certs", str(dep))
    assert made.returncode == 0, made.stderr
    certs = load_deploy(dep).certs_dir
    default_key = security.ca_dir_of(certs) / "ca.key"
    assert default_key.is_file() and not list(certs.rglob("ca.key"))
    assert security.readable_ca_keys(certs) == [default_key]
    _refused_for(_up_once(dep, tmp_path, "default"), default_key)

    shutil.rmtree(certs)
    shutil.rmtree(security.ca_dir_of(certs))
    made = _cli("certs", str(dep), "--ca", str(tmp_path / "offline-ca"))
    assert made.returncode == 0, made.stderr
    assert security.readable_ca_keys(certs) == []
    r = _up_once(dep, tmp_path, "offline")
    assert "ca.key" not in r.stderr and "readable" not in r.stderr, r.stderr
    assert r.returncode == 0, r.stderr


def test_plain_tcp_only_with_the_loud_flag(tmp_path: Path) -> None:
    data = yaml.safe_load((DEPLOY_DIR / "single-host.yaml").read_text())
    for key in ("robot", "gains"):
        data[key] = str((DEPLOY_DIR / data[key]).resolve())
    data["hosts"]["local"]["router"]["listen"] = ["tcp/127.0.0.1:7447"]
    p = tmp_path / "d.yaml"
    p.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match="mutual TLS"):
        load_deploy(p)
    data["security"] = {"insecure_no_tls": True}
    p.write_text(yaml.safe_dump(data))
    assert load_deploy(p).deploy.security.insecure_no_tls


# Zenoh 1.10 trace lines (checked), shortened only in the zenoh id
_CACHE = "2026-12-15T16:34:16.131Z TRACE rx-1 ThreadId(09) zenoh::net::routing::interceptor::access_control: "
_ID = "d940 on Interface(lo)+CertCommonName(recorder)+Transport(Tls)+d940"


def test_audit_reports_refused_messages_not_the_key_evaluation() -> None:
    t = [0.0]
    f = AuditFilter("[router] local", clock=lambda: t[0])
    key = f"{ROOT}/position/command"
    # evaluating a new key expression: one decision per kind, no message sent
    assert f.feed(_CACHE + f"ACL (ingress): caching permissions for `{key}` ...") is None
    for kind in ("Put", "Delete", "Declare Subscriber", "Declare/Undeclare Liveliness Token"):
        assert f.feed(_CACHE + f"{_ID} is unauthorized to {kind} (ingress) on {key}") is None
    # then the real puts: the first reported at once, the rest as a total at most once a second
    line = _CACHE + f"{_ID} is unauthorized to Put (ingress) on {key}"
    assert f.feed(line) == f"[router] local: ACL refused recorder Put (ingress) on {key} (total 1)"
    assert f.feed(line) is None
    t[0] = 1.5
    assert f.feed(line) == f"[router] local: ACL refused recorder Put (ingress) on {key} (total 3)"
    assert f.feed(_CACHE + f"{_ID} is authorized to Put (egress) on {key}") is None
    # a liveliness token, decided from the cache (the line names the Zenoh id only)
    tok = _CACHE + f"Using cached result: d940 is unauthorized to Liveliness Token (ingress) on {ROOT}/alive/replay"
    assert (
        f.feed(tok)
        == f"[router] local: ACL refused recorder Liveliness Token (ingress) on {ROOT}/alive/replay (total 1)"
    )
    assert f.feed("2026-12-15T16:37:49Z  WARN acc-0 zenoh_link_tls::unicast: peer sent no certificates.") is not None
