"""Who is live on a robot's bus: the services whose liveliness tokens a session sees.

The services use the tokens for status and the plant's start-up wait, never to arbitrate (see
:mod:`services.common.security` on liveliness and the ACL).
"""

from __future__ import annotations

import zenoh

from contracts import Keys


def live_on(session: zenoh.Session, keys: Keys, timeout: float = 1.0) -> set[str]:
    """The declared services of ``keys``' robot whose token ``session`` sees within ``timeout`` [s]."""
    live: set[str] = set()
    for reply in session.liveliness().get(keys.all_alive, timeout=timeout):
        if reply.ok is not None and (name := keys.alive_of(str(reply.ok.key_expr))) is not None:
            live.add(name)
    return live
