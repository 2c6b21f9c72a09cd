"""The security configuration without processes: the ACL generator, the certificates, the deploy
model's endpoint rule and the router's audit filter (on Zenoh 1.10's own log lines)."""

from __future__ import annotations

import datetime
from pathlib import Path

import pytest
import yaml
from cryptography import x509
from cryptography.x509.oid import NameOID

from contracts.graph import SERVICES, TOPICS, publication_keys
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
    routers = next(s for s in acl["subjects"] if s["id"] == "routers")
    assert routers["cert_common_names"] == ["router-rt", "router-supervisory"]


def test_certificates_name_each_identity_and_chain_to_the_ca(tmp_path: Path) -> None:
    files = security.make_certs(tmp_path, {"rt": ["10.0.0.1"], "supervisory": ["10.0.0.2"]}, days=30)
    assert (tmp_path / "ca.key") in files and (tmp_path / "ca.key").stat().st_mode & 0o077 == 0
    ca = x509.load_pem_x509_certificate((tmp_path / "ca.pem").read_bytes())
    for ident in (*SERVICES, "observer", "router-rt", "router-supervisory"):
        p = security.cert_paths(tmp_path, ident)
        cert = x509.load_pem_x509_certificate(p.cert.read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == ident
        cert.verify_directly_issued_by(ca)
        assert p.key.stat().st_mode & 0o077 == 0
        assert cert.not_valid_after_utc - datetime.datetime.now(datetime.UTC) < datetime.timedelta(days=31)
    rt = x509.load_pem_x509_certificate(security.cert_paths(tmp_path, "router-rt").cert.read_bytes())
    san = rt.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert [str(a) for a in san.get_values_for_type(x509.IPAddress)] == ["10.0.0.1"]
    # made again: the same CA, new leaf certificates
    security.make_certs(tmp_path, {"rt": ["10.0.0.1"]})
    assert x509.load_pem_x509_certificate((tmp_path / "ca.pem").read_bytes()) == ca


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
