"""Secure links: the mTLS certificates of a deployment and the access control of its sessions.

Certificates (:func:`make_certs`, ``leadthrough certs``), ECDSA P-256 / SHA-256, with the
``cryptography`` package:

* **An offline CA.** The CA (``ca.pem``, ``ca.key``, the ledger ``issued.txt`` of every
  certificate it signed, the deny list ``denied.txt``) has a folder of its own, by default
  ``<certs>-ca`` beside the deploy file's ``security.certs`` folder; the certs folder holds one
  folder per host, ``<certs>/<host>/``, with that host's identities (its router, the services it
  runs, the unplaced ``replay`` and ``pendant``, and the read-only ``observer``: ``<name>.pem`` /
  ``<name>.key``), ``ca.pem`` and ``denied.txt``, nothing else: copy ``<certs>/<host>/`` to each
  host and keep the CA folder off the shop floor. Keys are 0600 in 0700 folders, written through
  a fresh ``O_CREAT | O_EXCL | O_NOFOLLOW`` file renamed into place. ``leadthrough up`` and every
  router refuse a certs folder in which, or in whose default CA folder ``<certs>-ca`` beside it,
  a ``ca.key`` is readable (:func:`readable_ca_keys`; so ``leadthrough certs`` run on a host
  needs ``--ca`` elsewhere, or the CA folder moved off it), but in the single-machine
  development mode (``security.create: true``), where :func:`ensure_certs` makes everything on
  first use and the router warns that the CA key is on this machine.
* **Cell-bound names.** The common name carries the robot: ``<robot>.<identity>``
  (:func:`common_name`, e.g. ``fum_scara.plant``, ``fum_scara.router-rt``). The ACL subjects
  name these, so a certificate of another robot signed by the same CA authenticates (TLS
  accepts it) but matches no subject and the default-deny ACL drops everything it sends.
* **Router identities only between routers**, two ways. (1) Extended key usage: a router's
  certificate allows TLS client authentication only if its router dials other routers (its
  ``connect`` endpoints); rustls refuses it at the handshake on any other outgoing link (``certificate
  does not allow extended key usage for client authentication``, checked). (2) Pinned Zenoh ids:
  each router runs with a fixed id derived from robot and host (:func:`router_zid`), and the
  ACL's router subjects are certificate name *and* that id. A client or peer session holding a
  router certificate has its own id and matches no subject; claiming the router's id is refused
  by Zenoh itself while that router is connected (another kind of node with the id of a live
  transport: closed ``INVALID``; the router's own id: ``CONNECTION_TO_SELF``; checked). Not
  stopped: a holder of a stolen router key who runs a *router* with the router's id while the real
  one is away: that is the router, as far as any certificate check can tell.
* **Validity and renewal.** Certificates are valid :data:`DAYS` (90) days, the CA
  :data:`CA_DAYS`; ``close_link_on_expiration`` closes a link when its certificate expires.
  ``leadthrough certs --renew`` issues new keys and certificates for every identity with the same
  CA and puts the replaced serials on the deny list; ``--new-ca`` makes a new CA first, so every
  certificate of the old one is refused at the TLS handshake (the one real revocation there is).

The deny list (``denied.txt``, one serial in hex per line; ``leadthrough certs --revoke SERIAL``,
``--renew``) and what it does and does not stop. Zenoh 1.10.2's TLS configuration has no
certificate revocation list (its ``transport/link/tls`` keys: root CA, listen/connect key and
certificate, ``enable_mtls``, ``verify_name_on_connect``, ``close_link_on_expiration``, socket
buffers; its verifier checks the chain, validity and usage only), and ACL subjects match common
names, not serials, so a denied certificate cannot be told from its renewed successor on the
wire. What the list does: every router, service and client session of this code loads it from
its host folder and refuses to start with a certificate of its own that it lists
(:func:`check_own_certificate`), so a replaced or revoked certificate left on a host is noticed
and not used. What it does not do: stop anyone else's Zenoh session from presenting a denied
certificate (with its key); the routers accept it and grant its name's rights until it expires
(:data:`DAYS`) or the CA is replaced (``--renew --new-ca``), which is what to do when a key is
stolen.

:func:`acl` is the default-deny access control of every session of a deployment, generated
from the declared message graph (:data:`contracts.graph.TOPICS`): a service may put only the
keys it publishes (and its own events), declare subscribers only on the keys it subscribes,
declare only its own liveliness token; the routers pass everything between hosts; ``observer``
(tests, ``leadthrough status``) may only subscribe and query liveliness.

Liveliness: with zenoh 1.10.2 a foreign token (``alive/replay`` declared with the recorder's
certificate) is refused by these rules and nobody sees it (checked, tests/test_security.py;
older zenoh versions let tokens pass a default-deny ACL, eclipse-zenoh/zenoh#1562: keep the
pinned ``eclipse-zenoh>=1.10``); the services use tokens only for status and the plant's start-up
wait, never to arbitrate.

Zenoh enforces the ACL in the session that holds it, on its links. Services are peers and, told
each other's locators by the router, open direct links between themselves (checked: without an
ACL in the peers a recorder-certificate holder's put reached the plant over such a link). So the
same ACL goes into every router *and* every service session.
"""

from __future__ import annotations

import datetime
import fcntl
import hashlib
import ipaddress
import os
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from contracts.graph import PLACEABLE, SERVICES, publication_keys, subscription_keys

if TYPE_CHECKING:
    from cryptography.hazmat.primitives.asymmetric.ec import EllipticCurvePrivateKey
    from cryptography.x509 import Certificate

#: The identity of a read-only client (tests, ``leadthrough status``).
OBSERVER = "observer"
CA_NAME = "leadthrough-ca"
DAYS = 90  # validity of the service and router certificates [days]
CA_DAYS = 3 * 365  # validity of the CA [days]: renewed with ``leadthrough certs --renew --new-ca``
#: The deny list's file name (the CA folder's, copied into every host folder).
DENY_FILE = "denied.txt"
#: The CA's ledger: one line per certificate it signed (serial, common name, host, expiry).
ISSUED_FILE = "issued.txt"
#: Identities that are not placed on a host (started per run anywhere): every host gets them.
UNPLACED = tuple(s for s in SERVICES if s not in PLACEABLE)
#: Zenoh ACL message kinds used below.
_PUT = ["put", "delete"]
_SUB = ["declare_subscriber"]
_LIVE_OBSERVE = ["declare_liveliness_subscriber", "liveliness_query"]


def router_identity(host: str) -> str:
    """Identity (file name) of ``host``'s router certificate."""
    return f"router-{host}"


def common_name(robot: str, identity: str) -> str:
    """The certificate common name of ``identity`` in robot ``robot``'s cell: ``fum_scara.plant``."""
    return f"{robot}.{identity}"


def router_zid(robot: str, host: str) -> str:
    """The fixed Zenoh id of robot ``robot``'s router on ``host`` (32 hex digits, from a hash of
    both: every host computes the same from the deploy file). Not a secret: a binding the ACL
    checks beside the certificate name (see the module docstring)."""
    z = hashlib.sha256(f"leadthrough/{robot}/router/{host}".encode()).hexdigest()[:32]
    # no zero nibble at either end, so the id reads back the same however Zenoh prints it
    return ("1" if z[0] == "0" else z[0]) + z[1:-1] + ("1" if z[-1] == "0" else z[-1])


def ca_dir_of(certs_dir: Path) -> Path:
    """The default CA folder of the certs folder ``certs_dir``: ``<certs>-ca`` beside it."""
    return certs_dir.with_name(certs_dir.name + "-ca")


def host_dir(certs_dir: Path, host: str) -> Path:
    """The folder of ``host``'s identities in the certs folder ``certs_dir``."""
    return certs_dir / host


@dataclass(frozen=True)
class CertPaths:
    """Where one identity's files are: the CA certificate, its certificate and private key."""

    ca: Path
    cert: Path
    key: Path


def cert_paths(directory: Path, identity: str) -> CertPaths:
    """The files of ``identity`` in the (host) certificate folder ``directory``."""
    return CertPaths(directory / "ca.pem", directory / f"{identity}.pem", directory / f"{identity}.key")


@dataclass(frozen=True)
class HostPlan:
    """One host's certificates: its router's endpoint addresses (the subject alternative names
    of every certificate of the host), the identities it holds, and whether its router dials
    other routers (then its certificate may authenticate as a TLS client)."""

    addresses: list[str]
    identities: list[str]
    router_dials: bool = False


def plan(hosts: Mapping[str, Any]) -> dict[str, HostPlan]:
    """The certificates of every host of a deploy file (``hosts``: ``Deploy.hosts``)."""
    out = {}
    for h, hc in hosts.items():
        idents = [router_identity(h), *[s for s in SERVICES if s in hc.services or s in UNPLACED], OBSERVER]
        addrs = sorted({_endpoint_address(e) for e in hc.router.listen})
        out[h] = HostPlan(addrs, idents, bool(hc.router.connect))
    return out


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


def _private_dir(path: Path) -> Path:
    """Make ``path`` (and its parents) a folder of its owner only (0700); refuse a symlink."""
    if path.is_symlink():
        raise ValueError(f"{path}: is a symbolic link; a key folder must be a real folder")
    path.mkdir(parents=True, exist_ok=True, mode=0o700)
    os.chmod(path, 0o700)
    return path


def _write(path: Path, data: bytes, mode: int) -> None:
    """Write ``data`` to ``path`` with ``mode``: into a new file made with O_EXCL|O_NOFOLLOW
    (no symlink or file planted at the temporary name is followed or reused), then renamed over
    ``path`` (a rename replaces a symlink at ``path``, never writes through it)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, mode)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, mode)  # the umask may have taken bits off a public file
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _write_private(path: Path, data: bytes) -> None:
    """A private key: readable by its owner only (0600)."""
    _write(path, data, 0o600)


def _write_public(path: Path, data: bytes) -> None:
    _write(path, data, 0o644)


def identities(hosts: dict[str, list[str]]) -> dict[str, list[str]]:
    """Every identity of a deployment -> every address one of its certificates may name
    (``hosts``: host name -> its router's endpoint addresses). Which host holds which identity,
    and the addresses each host's certificates name (its own), is :func:`plan`'s."""
    every = sorted({a for addrs in hosts.values() for a in addrs})
    out: dict[str, list[str]] = {s: every for s in SERVICES}
    out[OBSERVER] = every
    for h, addrs in hosts.items():
        out[router_identity(h)] = sorted(set(addrs))
    return out


def parse_serial(text: str) -> int:
    """A certificate serial number from hex (``0x`` and ``:`` allowed, any case), as ``openssl
    x509 -serial`` and ``leadthrough certs`` print it."""
    t = text.strip().lower().removeprefix("0x").replace(":", "")
    try:
        v = int(t, 16)
    except ValueError:
        raise ValueError(f"not a certificate serial (hex): {text!r}") from None
    if v <= 0:
        raise ValueError(f"not a certificate serial (hex): {text!r}")
    return v


def denied_serials(path: Path) -> set[int]:
    """The serials of a deny list file (one hex serial per line, ``#`` comments); empty if none."""
    if not path.is_file():
        return set()
    out = set()
    for n, line in enumerate(path.read_text().splitlines(), 1):
        word = line.split("#", 1)[0].strip().split()
        if word:
            try:
                out.add(parse_serial(word[0]))
            except ValueError as exc:
                raise ValueError(f"{path}:{n}: {exc}") from None
    return out


def _ledger(ca_dir: Path) -> dict[int, str]:
    """Serial -> the ledger line of every certificate the CA in ``ca_dir`` signed."""
    p = ca_dir / ISSUED_FILE
    out = {}
    if p.is_file():
        for line in p.read_text().splitlines():
            if line.strip() and not line.startswith("#"):
                out[parse_serial(line.split()[0])] = line
    return out


def _deny(ca_dir: Path, serials: Mapping[int, str]) -> None:
    """Add ``serials`` (serial -> why) to the CA's deny list."""
    p = ca_dir / DENY_FILE
    have = denied_serials(p)
    text = p.read_text() if p.is_file() else "# serials denied by leadthrough certs (--renew, --revoke)\n"
    for s, why in serials.items():
        if s not in have:
            text += f"{s:X}  # {why}\n"
    _write_public(p, text.encode())


def revoke(ca_dir: Path, serials: Iterable[int]) -> list[str]:
    """Put ``serials`` on the deny list of the CA in ``ca_dir``; they must be in its ledger.
    Returns the ledger lines of the serials denied (copy the list to the hosts with
    ``leadthrough certs``; see the module docstring for what it stops)."""
    ledger = _ledger(ca_dir)
    lines = []
    for s in serials:
        if s not in ledger:
            raise ValueError(f"serial {s:X}: not issued by the CA in {ca_dir} (see its {ISSUED_FILE})")
        lines.append(ledger[s])
    _deny(ca_dir, {parse_serial(ln.split()[0]): "revoked: " + " ".join(ln.split()[1:3]) for ln in lines})
    return lines


def _readable_file(p: Path) -> bool:
    """Whether ``p`` is a file this process can read (one in a folder it may not enter: no)."""
    try:
        return p.is_file() and os.access(p, os.R_OK)
    except OSError:
        return False


def readable_ca_keys(certs_dir: Path) -> list[Path]:
    """Every ``ca.key`` this process can read in the two places a CA key of the certs folder
    ``certs_dir`` lands: anywhere under ``certs_dir`` (a careless copy into a host's folder), and
    the default CA folder beside it, ``ca_dir_of(certs_dir) / "ca.key"`` (where ``leadthrough
    certs`` puts it without ``--ca``). A folder this process cannot enter holds nothing it can
    read. A CA made elsewhere (``--ca``) and moved offline is not looked for."""
    found: set[Path] = set()
    try:
        if certs_dir.is_dir():
            found.update(p for p in certs_dir.rglob("ca.key") if _readable_file(p))
    except OSError:
        pass
    default = ca_dir_of(certs_dir) / "ca.key"
    if _readable_file(default):
        found.add(default)
    return sorted(found)


def check_own_certificate(paths: CertPaths, robot: str, identity: str, deny_file: Path) -> int:
    """Check the certificate of ``identity`` before a session uses it: its common name is of
    robot ``robot``'s cell, and its serial is not on the deny list ``deny_file``. Returns the
    serial; raises ValueError (one line) otherwise."""
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    cert = x509.load_pem_x509_certificate(paths.cert.read_bytes())
    names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    cn = str(names[0].value) if names else ""
    want = common_name(robot, identity)
    if cn != want:
        raise ValueError(
            f"{paths.cert}: common name {cn!r}, not {want!r} (certificates of another cell, or of the old "
            "scheme: make new ones with `leadthrough certs --renew`)"
        )
    if cert.serial_number in denied_serials(deny_file):
        raise ValueError(
            f"{paths.cert}: serial {cert.serial_number:X} is on the deny list {deny_file}: install this host's "
            "renewed certificates (`leadthrough certs --renew`)"
        )
    return int(cert.serial_number)


def make_certs(
    certs_dir: Path,
    robot: str,
    hosts: Mapping[str, HostPlan],
    *,
    ca_dir: Path | None = None,
    days: int = DAYS,
    renew: bool = False,
    new_ca: bool = False,
) -> list[Path]:
    """Issue the certificates of robot ``robot``'s deployment; returns the files written.

    The CA is in ``ca_dir`` (default :func:`ca_dir_of`; made if missing, or anew with
    ``new_ca``); each host's identities, ``ca.pem`` and the deny list go to
    ``<certs_dir>/<host>/``. Identities that have their files already keep them unless
    ``renew`` (or ``new_ca``): then each gets a new key and certificate and the one it replaces
    goes on the deny list. Every issued certificate is recorded in the CA's ledger.
    """
    if not 1 <= days <= 3650:
        raise ValueError(f"days: {days}: a certificate's validity must be 1-3650 days")
    ca = ca_dir or ca_dir_of(certs_dir)
    _check_apart(ca, certs_dir)
    _private_dir(ca)
    _private_dir(certs_dir)
    now = datetime.datetime.now(datetime.UTC) - datetime.timedelta(minutes=5)  # clock skew between hosts
    written: list[Path] = []
    loaded = None if new_ca else _load_ca(ca)
    if loaded is None:
        new_ca = True
        loaded = _new_ca(now)
        written += _write_pair(ca / "ca.key", ca / "ca.pem", *loaded)
    ca_key, ca_cert = loaded
    signer = _Signer(ca_cert, ca_key, now, days)
    replaced: dict[int, str] = {}
    ledger = (ca / ISSUED_FILE).read_text() if (ca / ISSUED_FILE).is_file() else "# serial common-name host not-after\n"
    for host, hp in hosts.items():
        hdir = _private_dir(host_dir(certs_dir, host))
        for ident in hp.identities:
            p = cert_paths(hdir, ident)
            if p.cert.is_file() and p.key.is_file() and not (renew or new_ca):
                continue
            if p.cert.is_file():
                replaced[_serial_of(p.cert)] = f"replaced: {host}/{ident}"
            ledger += signer.issue(p, robot, host, ident, hp)
            written += [p.cert, p.key]
    _write_public(ca / ISSUED_FILE, ledger.encode())
    if replaced and not new_ca:  # with a new CA the old certificates fail at the handshake anyway
        _deny(ca, replaced)
    return written + _hand_out(ca, certs_dir, hosts, signer.cert)


def _check_apart(ca: Path, certs_dir: Path) -> None:
    """Refuse a CA folder ``ca`` that is the certs folder ``certs_dir``, or inside or around it."""
    c_abs, ca_abs = certs_dir.resolve(), ca.resolve()
    if ca_abs in (c_abs, *c_abs.parents) or c_abs in ca_abs.parents:
        raise ValueError(f"{ca}: the CA folder must be neither the certs folder {certs_dir} nor inside or around it")


def _serial_of(cert_file: Path) -> int:
    """The serial number of the PEM certificate in ``cert_file``."""
    from cryptography import x509

    return int(x509.load_pem_x509_certificate(cert_file.read_bytes()).serial_number)


def _load_ca(ca: Path) -> tuple[EllipticCurvePrivateKey, Certificate] | None:
    """The key and certificate of the CA in folder ``ca``; None if either file is missing."""
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ec

    ca_pem, ca_key_path = ca / "ca.pem", ca / "ca.key"
    if not (ca_pem.is_file() and ca_key_path.is_file()):
        return None
    ca_cert = x509.load_pem_x509_certificate(ca_pem.read_bytes())
    loaded = serialization.load_pem_private_key(ca_key_path.read_bytes(), None)
    if not isinstance(loaded, ec.EllipticCurvePrivateKey):
        raise ValueError(f"{ca_key_path}: not an EC private key")
    return loaded, ca_cert


def _new_ca(now: datetime.datetime) -> tuple[EllipticCurvePrivateKey, Certificate]:
    """A new CA key and its self-signed certificate, valid from ``now`` for :data:`CA_DAYS`:
    it signs certificates (path length 0) and nothing else."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    ca_key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, CA_NAME)])
    usage = x509.KeyUsage(
        digital_signature=True,
        key_cert_sign=True,
        crl_sign=True,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=False,
        encipher_only=False,
        decipher_only=False,
    )
    ca_cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now)
        .not_valid_after(now + datetime.timedelta(days=CA_DAYS))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(usage, critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    return ca_key, ca_cert


def _write_pair(key_path: Path, cert_path: Path, key: EllipticCurvePrivateKey, cert: Certificate) -> list[Path]:
    """Write ``key`` (PKCS#8 PEM, private) and ``cert`` (PEM, public); returns the two paths."""
    from cryptography.hazmat.primitives import serialization

    pem = serialization.Encoding.PEM
    _write_private(key_path, key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()))
    _write_public(cert_path, cert.public_bytes(pem))
    return [cert_path, key_path]


@dataclass(frozen=True)
class _Signer:
    """The CA signing a deployment's certificates, each valid from ``now`` for ``days``."""

    cert: Certificate
    key: EllipticCurvePrivateKey
    now: datetime.datetime
    days: int

    def issue(self, p: CertPaths, robot: str, host: str, ident: str, hp: HostPlan) -> str:
        """Write a new key and certificate of ``ident`` on ``host`` to ``p``; returns its line
        of the CA's ledger. Server authentication for every identity; client authentication
        too, but for a router that dials no other router."""
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

        cn = common_name(robot, ident)
        router = ident == router_identity(host)
        usage = [ExtendedKeyUsageOID.SERVER_AUTH]
        if not router or hp.router_dials:  # a router authenticates as a client only to dial routers
            usage.append(ExtendedKeyUsageOID.CLIENT_AUTH)
        key = ec.generate_private_key(ec.SECP256R1())
        serial = x509.random_serial_number()
        cert = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)]))
            .issuer_name(self.cert.subject)
            .public_key(key.public_key())
            .serial_number(serial)
            .not_valid_before(self.now)
            .not_valid_after(self.now + datetime.timedelta(days=self.days))
            .add_extension(x509.SubjectAlternativeName(_san(hp.addresses)), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage(usage), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(self.key.public_key()), critical=False)
            .sign(self.key, hashes.SHA256())
        )
        _write_pair(p.key, p.cert, key, cert)
        return f"{serial:X} {cn} {host} {cert.not_valid_after_utc.date().isoformat()}\n"


def _hand_out(ca: Path, certs_dir: Path, hosts: Mapping[str, HostPlan], ca_cert: Certificate) -> list[Path]:
    """Copy the CA certificate and the deny list into every host's folder; returns the files."""
    from cryptography.hazmat.primitives import serialization

    deny = (ca / DENY_FILE).read_bytes() if (ca / DENY_FILE).is_file() else b"# no serials denied\n"
    written: list[Path] = []
    for host in hosts:
        hdir = host_dir(certs_dir, host)
        _write_public(hdir / "ca.pem", ca_cert.public_bytes(serialization.Encoding.PEM))
        _write_public(hdir / DENY_FILE, deny)
        written += [hdir / "ca.pem", hdir / DENY_FILE]
    return written


def ensure_certs(certs_dir: Path, robot: str, hosts: Mapping[str, HostPlan], host: str, needed: Iterable[str]) -> bool:
    """The development mode (``security.create``): make the deployment's CA (in
    :func:`ca_dir_of`) and certificates unless ``host``'s folder has every ``needed`` identity
    already; True if they were made now. Safe when several processes call it at once."""
    _private_dir(certs_dir)
    hdir = host_dir(certs_dir, host)

    def _complete() -> bool:
        return all(
            p.ca.is_file() and p.cert.is_file() and p.key.is_file() for p in (cert_paths(hdir, i) for i in needed)
        )

    if _complete():
        return False
    with open(certs_dir / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if _complete():
            return False
        make_certs(certs_dir, robot, hosts)
    print(
        f"[security] made a CA in {ca_dir_of(certs_dir)} and mTLS certificates in {certs_dir} (security.create)",
        file=sys.stderr,
        flush=True,
    )
    return True


def tls_config(paths: CertPaths) -> dict[str, Any]:
    """The ``transport/link/tls`` section of a Zenoh config: mutual TLS with this identity; a
    link closes when its certificate expires."""
    return {
        "root_ca_certificate": str(paths.ca),
        "listen_private_key": str(paths.key),
        "listen_certificate": str(paths.cert),
        "connect_private_key": str(paths.key),
        "connect_certificate": str(paths.cert),
        "enable_mtls": True,
        "verify_name_on_connect": True,
        "close_link_on_expiration": True,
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


def acl(root: str, hosts: Iterable[str], robot: str | None = None) -> dict[str, Any]:
    """The default-deny ``access_control`` section for robot key root ``root``
    (``leadthrough/<robot>``) and the routers of ``hosts``. Subjects are the certificate common
    names of robot ``robot``'s cell (default: the last part of ``root``); a router's subject is
    its name *and* its pinned Zenoh id (:func:`router_zid`). See the module docstring."""
    cell = robot or root.rsplit("/", 1)[-1]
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
        subjects.append({"id": s, "cert_common_names": [common_name(cell, s)]})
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
    subjects.append({"id": OBSERVER, "cert_common_names": [common_name(cell, OBSERVER)]})
    observer_rules = ["observer-sub", "observer-egress", "any-declare", "any-live", "live-observe"]
    policies.append({"rules": observer_rules, "subjects": [OBSERVER]})
    # routers: everything of this robot, both ways (they forward between hosts); each one only
    # with its own certificate and its own pinned id, so a router certificate in a client or a
    # peer session matches nothing
    host_list = list(hosts)
    routers = [router_identity(h) for h in host_list]
    all_msgs = [*_PUT, *_SUB, "liveliness_token", *_LIVE_OBSERVE]
    rules.append(_rule("router-all", all_msgs, ["ingress", "egress"], everything))
    for h, r in zip(host_list, routers, strict=True):
        subjects.append({"id": r, "cert_common_names": [common_name(cell, r)], "zids": [router_zid(cell, h)]})
    policies.append({"rules": ["router-all"], "subjects": routers})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}
