"""The servo hop's far end for the benchmarks: echo every plant state back as a motor command.

``python -m bench._echo DEPLOY MODE`` opens a session (``MODE``: ``peer`` or ``client``) with
the position controller's identity (its certificate, its ACL) on the real keys and answers each
payload on ``plant/state/*`` with the same bytes on ``position/command``, with no service logic:
the bare cost of a round trip. Prints ``ready`` once subscribed; ends on the payload ``stop``.
"""

from __future__ import annotations

import queue
import sys

import zenoh

from contracts import Keys
from services.common.deploy import load_deploy
from services.common.robot import load_robot
from services.runtime.session import session_config


def main() -> None:
    """Echo until ``stop``."""
    keys = Keys(load_robot().name)
    conf = session_config(load_deploy(sys.argv[1]), "local", mode=sys.argv[2], identity="position")
    with zenoh.open(conf) as s:
        q: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        sub = s.declare_subscriber(keys.plant_state, lambda m: q.put(m.payload.to_bytes()))
        pub = s.declare_publisher(
            keys.command,
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        print("ready", flush=True)
        while True:
            m = q.get()
            pub.put(m)
            if m == b"stop":
                break
        sub.undeclare()
        pub.undeclare()


if __name__ == "__main__":
    main()
