"""Who is live on a robot's bus: the services whose liveliness tokens a session sees.

The services use the tokens for status and the plant's start-up wait, never to arbitrate (see
:mod:`services.common.security` on liveliness and the ACL).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Protocol

import zenoh

from contracts import Keys


class OnBus(Protocol):
    """A session on a robot's bus whose loop runs while ``running`` (a
    :class:`~services.runtime.node.Node`)."""

    running: bool

    @property
    def session(self) -> zenoh.Session: ...

    @property
    def keys(self) -> Keys: ...


def live_on(session: zenoh.Session, keys: Keys, timeout: float = 1.0) -> set[str]:
    """The declared services of ``keys``' robot whose token ``session`` sees within ``timeout`` [s]."""
    live: set[str] = set()
    for reply in session.liveliness().get(keys.all_alive, timeout=timeout):
        if reply.ok is not None and (name := keys.alive_of(str(reply.ok.key_expr))) is not None:
            live.add(name)
    return live


def wait_alive(node: OnBus, services: Sequence[str], timeout: float) -> list[str]:
    """Wait until every service in ``services`` holds its liveliness token; return those missing."""
    deadline = time.monotonic() + timeout
    missing = list(services)
    while missing and time.monotonic() < deadline and node.running:
        live = live_on(node.session, node.keys, 0.5)
        missing = [s for s in services if s not in live]
        if missing:
            time.sleep(0.05)
    return missing
