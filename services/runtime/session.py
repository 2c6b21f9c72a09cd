"""The Zenoh session of a service or a router: endpoints, mTLS identity and the access control.

Used by every :class:`~services.runtime.node.Node`, the host's router, the launcher and the bus
clients beside a running system (the pendant's bridge, the benchmarks, the tests).
"""

from __future__ import annotations

import json
import sys

import zenoh

from contracts import Keys
from services.common import security
from services.common.config import ConfigError
from services.common.deploy import LoadedDeploy
from services.common.robot import load_robot


def _endpoint_host(endpoint: str) -> str:
    """``tcp/127.0.0.1:7447`` -> ``tcp/127.0.0.1``."""
    proto, _, rest = endpoint.partition("/")
    host = rest.rsplit(":", 1)[0]
    return f"{proto}/{host}"


def session_config(deploy: LoadedDeploy, host: str, mode: str = "peer", identity: str | None = None) -> zenoh.Config:
    """Zenoh config for a service (``peer``, connecting to its host's router) or a ``router``.

    ``identity``: whose certificate the session presents (default: ``router-<host>`` for a
    router, else the read-only ``observer``); see :func:`secure_session`.
    """
    d = deploy.deploy
    if host not in d.hosts:
        raise KeyError(f"{deploy.path}: hosts: no host named {host!r}; hosts are {sorted(d.hosts)}")
    router = d.hosts[host].router
    c = zenoh.Config()
    secure_session(c, deploy, mode, identity or (security.router_identity(host) if mode == "router" else None), host)
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", json.dumps(d.scouting_multicast))
    if mode == "router":
        c.insert_json5("listen/endpoints", json.dumps(router.listen))
        c.insert_json5("connect/endpoints", json.dumps(router.connect))
    else:
        c.insert_json5("connect/endpoints", json.dumps(router.listen))
        if mode == "peer":
            c.insert_json5("listen/endpoints", json.dumps([f"{_endpoint_host(router.listen[0])}:0"]))
    return c


def secure_session(c: zenoh.Config, deploy: LoadedDeploy, mode: str, identity: str | None, host: str) -> None:
    """mTLS with ``identity``'s certificate from ``host``'s certificate folder (made on first use
    if the deploy file says ``security.create``), checked first (its cell's common name, not on
    the deny list); a router runs with its pinned Zenoh id; the deployment's default-deny ACL in
    routers and peers (a client's traffic passes its router's ACL). A router refuses a certs
    folder with a readable ``ca.key`` in it or in its default CA folder ``<certs>-ca`` beside it
    (:func:`~services.common.security.readable_ca_keys`; the development mode only warns). With
    ``security.insecure_no_tls``: nothing, said loudly. See :mod:`services.common.security`."""
    d = deploy.deploy
    if d.security.insecure_no_tls:
        print(
            f"WARNING [{identity or mode}] {deploy.path}: security.insecure_no_tls: plain TCP, no authentication, "
            "no access control: anyone who reaches a router can move the robot",
            file=sys.stderr,
            flush=True,
        )
        return
    ident = identity or security.OBSERVER
    robot = load_robot(deploy.robot_path).name
    folder = deploy.own_certs or security.host_dir(deploy.certs_dir, host)
    paths = security.cert_paths(folder, ident)
    if d.security.create:
        security.ensure_certs(deploy.certs_dir, robot, security.plan(d.hosts), host, [ident])
    if mode == "router":
        keys = security.readable_ca_keys(deploy.certs_dir)
        if keys and not d.security.create:
            raise ConfigError(f"{deploy.path}: security.certs: the CA key {keys[0]} is readable: move it offline")
        if d.security.create and keys:
            print(
                f"[security] WARNING {host}: the CA key {keys[0]} is on this machine (security.create: development "
                "only; whoever reads it can mint any identity)",
                file=sys.stderr,
                flush=True,
            )
    for p in (paths.ca, paths.cert, paths.key):
        if not p.is_file():
            raise ConfigError(
                f"{deploy.path}: security.certs: no {p} (make them with `leadthrough certs {deploy.path}` and "
                f"copy {folder.name}/ to host {host})"
            )
    try:
        security.check_own_certificate(paths, robot, ident, folder / security.DENY_FILE)
    except ValueError as exc:
        raise ConfigError(f"{deploy.path}: security.certs: {exc}") from None
    c.insert_json5("transport/link/tls", json.dumps(security.tls_config(paths)))
    if mode == "router":
        c.insert_json5("id", json.dumps(security.router_zid(robot, host)))
    if mode != "client":
        c.insert_json5("access_control", json.dumps(security.acl(Keys(robot).root, list(d.hosts), robot)))
