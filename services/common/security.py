"""Secure links: the mTLS certificates of a deployment and the access control of its sessions.

* :func:`make_certs` writes a root CA and one certificate + key per service and router of a
  deploy file (common name = the service name, or ``router-<host>`` for a host's router), with
  the ``cryptography`` package: ECDSA P-256, SHA-256, valid ``days`` days. Each certificate's
  subject alternative names are ``localhost`` and every address of its host's router endpoints,
  so ``verify_name_on_connect`` holds on whichever host it runs. The CA key stays in the folder
  (``ca.key``): keep it off the shop floor once the certificates are made.
* :func:`ensure_certs` makes them on first use (``security.create: true``, the embedded
  single-host default), under a file lock so processes that start together make them once.
* :func:`acl` is the default-deny access control of every session of a deployment, generated
  from the declared message graph (:data:`contracts.graph.TOPICS`): a service may put only the
  keys it publishes (and its own events), declare subscribers only on the keys it subscribes,
  declare only its own liveliness token; the routers (subject ``router-<host>``) pass everything
  between hosts; ``observer`` (tests, ``leadthrough status``) may only subscribe and query
  liveliness. Subjects are matched by certificate common name.

Liveliness: with zenoh 1.10.2 a foreign token (``alive/replay`` declared with the recorder's
certificate) is refused by these rules and nobody sees it (checked, tests/test_security.py),
although zenoh issue 1562 reports tokens passing a default-deny ACL in older versions; the
services use tokens only for status and the plant's start-up wait, never to arbitrate.

Zenoh enforces the ACL in the session that holds it, on its links. Services are peers and, told
each other's locators by the router, open direct links between themselves (checked: without an
ACL in the peers a recorder-certificate holder's put reached the plant over such a link). So the
same ACL goes into every router *and* every service session.
"""

from __future__ import annotations

import datetime
import fcntl
import ipaddress
import os
import sys
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from contracts.graph import SERVICES, publication_keys, subscription_keys

#: The identity of a read-only client (tests, ``leadthrough status``).
OBSERVER = "observer"
CA_NAME = "leadthrough-ca"
DAYS = 825  # validity of the service certificates [days] (the CA/Browser Forum's old maximum)
#: Zenoh ACL message kinds used below.
_PUT = ["put", "delete"]
_SUB = ["declare_subscriber"]
_LIVE_OBSERVE = ["declare_liveliness_subscriber", "liveliness_query"]


def router_identity(host: str) -> str:
    """Common name of ``host``'s router certificate."""
    return f"router-{host}"


@dataclass(frozen=True)
class CertPaths:
    """Where one identity's files are: the CA certificate, its certificate and private key."""

    ca: Path
    cert: Path
    key: Path


def cert_paths(directory: Path, identity: str) -> CertPaths:
    """The files of ``identity`` in the certificate folder ``directory``."""
    return CertPaths(directory / "ca.pem", directory / f"{identity}.pem", directory / f"{identity}.key")


def _endpoint_address(endpoint: str) -> str:
    """``tls/10.0.0.1:7447`` -> ``10.0.0.1`` (``[::1]`` -> ``::1``)."""
    rest = endpoint.partition("/")[2]
    return rest.rpartition(":")[0].strip("[]")


def _san(names: Iterable[str]) -> list[Any]:
    from cryptography import x509

    out: list[Any] = [x509.DNSName("localhost")]
    seen = {"localhost"}
    for n in names:
        if not n or n in seen:
            continue
        seen.add(n)
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(n)))
        except ValueError:
            out.append(x509.DNSName(n))
    return out


def _write_private(path: Path, data: bytes) -> None:
    """Write a private key readable by its owner only (0600), atomically."""
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def _write_public(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def identities(hosts: dict[str, list[str]]) -> dict[str, list[str]]:
    """Every identity of a deployment -> the host names/addresses its certificate names.

    ``hosts``: host name -> its router's endpoint addresses. Services may run on any host (a
    service moved between hosts keeps its certificate), so a service certificate names every
    host's addresses; a router names its own.
    """
    every = sorted({a for addrs in hosts.values() for a in addrs})
    out: dict[str, list[str]] = {s: every for s in SERVICES}
    out[OBSERVER] = every
    for h, addrs in hosts.items():
        out[router_identity(h)] = sorted(set(addrs))
    return out


def make_certs(directory: Path, hosts: dict[str, list[str]], days: int = DAYS) -> list[Path]:
    """Write ``ca.pem``/``ca.key`` and ``<identity>.pem``/``.key`` for every identity of a
    deployment (see :func:`identities`) into ``directory``; returns the files written.

    An existing CA in ``directory`` is reused (adding a host keeps the other certificates valid).
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    directory.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.UTC) - datetime.timedelta(minutes=5)  # clock skew between hosts
    pem = serialization.Encoding.PEM
    pkcs8 = serialization.PrivateFormat.PKCS8
    plain = serialization.NoEncryption()
    ca_pem, ca_key_path = directory / "ca.pem", directory / "ca.key"
    written: list[Path] = []
    if ca_pem.is_file() and ca_key_path.is_file():
        ca_cert = x509.load_pem_x509_certificate(ca_pem.read_bytes())
        loaded = serialization.load_pem_private_key(ca_key_path.read_bytes(), None)
        if not isinstance(loaded, ec.EllipticCurvePrivateKey):
            raise ValueError(f"{ca_key_path}: not an EC private key")
        ca_key = loaded
    else:
        ca_key = ec.generate_private_key(ec.SECP256R1())
        name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, CA_NAME)])
        ca_cert = (
            x509.CertificateBuilder()
            .subject_name(name)
            .issuer_name(name)
            .public_key(ca_key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now)
            .not_valid_after(now + datetime.timedelta(days=days + 365))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(
                x509.KeyUsage(
                    digital_signature=True,
                    key_cert_sign=True,
                    crl_sign=True,
                    content_commitment=False,
                    key_encipherment=False,
                    data_encipherment=False,
                    key_agreement=False,
                    encipher_only=False,
                    decipher_only=False,
                ),
                critical=True,
            )
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256())
        )
        _write_private(ca_key_path, ca_key.private_bytes(pem, pkcs8, plain))
        _write_public(ca_pem, ca_cert.public_bytes(pem))
        written += [ca_pem, ca_key_path]
    for ident, names in identities(hosts).items():
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, ident)]))
            .issuer_name(ca_cert.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now)
            .not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.SubjectAlternativeName(_san(names)), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(
                x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                critical=False,
            )
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256())
        )
        p = cert_paths(directory, ident)
        _write_private(p.key, key.private_bytes(pem, pkcs8, plain))
        _write_public(p.cert, cert.public_bytes(pem))
        written += [p.cert, p.key]
    return written


def host_addresses(routers: dict[str, list[str]]) -> dict[str, list[str]]:
    """Host -> the addresses of its router's endpoints (``routers``: host -> listen endpoints)."""
    return {h: sorted({_endpoint_address(e) for e in eps}) for h, eps in routers.items()}


def ensure_certs(directory: Path, routers: dict[str, list[str]], needed: Iterable[str]) -> bool:
    """Make the deployment's certificates in ``directory`` unless every ``needed`` identity has
    its files already; True if they were made now. Safe when several processes call it at once."""
    directory.mkdir(parents=True, exist_ok=True)

    def _complete() -> bool:
        return all(
            p.ca.is_file() and p.cert.is_file() and p.key.is_file() for p in (cert_paths(directory, i) for i in needed)
        )

    if _complete():
        return False
    with open(directory / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if _complete():
            return False
        make_certs(directory, host_addresses(routers))
    print(f"[security] made a CA and mTLS certificates in {directory}", file=sys.stderr, flush=True)
    return True


def tls_config(paths: CertPaths) -> dict[str, Any]:
    """The ``transport/link/tls`` section of a Zenoh config: mutual TLS with this identity."""
    return {
        "root_ca_certificate": str(paths.ca),
        "listen_private_key": str(paths.key),
        "listen_certificate": str(paths.cert),
        "connect_private_key": str(paths.key),
        "connect_certificate": str(paths.cert),
        "enable_mtls": True,
        "verify_name_on_connect": True,
    }


def _rule(rid: str, messages: list[str], flows: list[str], keys: Iterable[str]) -> dict[str, Any]:
    return {"id": rid, "messages": messages, "flows": flows, "permission": "allow", "key_exprs": sorted(set(keys))}


def _sub_keys(keys: Iterable[str]) -> set[str]:
    """Subscription keys and their one-level wildcard (``plant/state/servo`` -> ``plant/state/*``
    too): a service may subscribe a family of keys it is a subscriber of with one expression."""
    out = set()
    for k in keys:
        out.add(k)
        if "/" in k:
            out.add(k.rpartition("/")[0] + "/*")
    return out


def acl(root: str, hosts: Iterable[str]) -> dict[str, Any]:
    """The default-deny ``access_control`` section for robot key root ``root``
    (``leadthrough/<robot>``) and the routers of ``hosts``. See the module docstring."""
    rules: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []

    def under(keys: Iterable[str]) -> list[str]:
        return [f"{root}/{k}" for k in keys]

    everything = [f"{root}/**"]
    alive_all = [f"{root}/alive/*"]
    # what anyone authenticated may receive and watch: data it subscribes, liveliness of all
    for s in SERVICES:
        pubs = publication_keys(s)
        subs = ["**"] if s == "recorder" else _sub_keys(subscription_keys(s))
        ids = [f"{s}-put", f"{s}-sub", f"{s}-alive", f"{s}-egress"]
        rules += [
            _rule(ids[0], _PUT, ["ingress"], under(pubs)),
            _rule(ids[1], _SUB, ["ingress"], under(subs)),
            _rule(ids[2], ["liveliness_token"], ["ingress"], [f"{root}/alive/{s}"]),
            # to the service: the data it subscribes, others' subscriptions and tokens
            _rule(ids[3], _PUT, ["egress"], everything if s == "recorder" else under(subscription_keys(s))),
        ]
        subjects.append({"id": s, "cert_common_names": [s]})
        policies.append({"rules": [*ids, "any-declare", "any-live"], "subjects": [s]})
    rules += [
        # declarations travel both ways so routing works; they carry no data
        _rule("any-declare", _SUB, ["egress"], everything),
        _rule("any-live", ["liveliness_token", *_LIVE_OBSERVE], ["egress"], alive_all),
        _rule("live-observe", _LIVE_OBSERVE, ["ingress"], alive_all),
    ]
    for p in policies:
        p["rules"].append("live-observe")
    # the observer: reads everything, puts nothing
    rules.append(_rule("observer-sub", _SUB, ["ingress"], everything))
    rules.append(_rule("observer-egress", _PUT, ["egress"], everything))
    subjects.append({"id": OBSERVER, "cert_common_names": [OBSERVER]})
    observer_rules = ["observer-sub", "observer-egress", "any-declare", "any-live", "live-observe"]
    policies.append({"rules": observer_rules, "subjects": [OBSERVER]})
    # routers: everything of this robot, both ways (they forward between hosts)
    routers = [router_identity(h) for h in hosts]
    all_msgs = [*_PUT, *_SUB, "liveliness_token", *_LIVE_OBSERVE]
    rules.append(_rule("router-all", all_msgs, ["ingress", "egress"], everything))
    subjects.append({"id": "routers", "cert_common_names": routers})
    policies.append({"rules": ["router-all"], "subjects": ["routers"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}
