"""The service registry: every service of a robot's bus, in launch order.

One list for the deploy files (which services a host may run), the process entry point, the
launcher (start order: the recorder first, so it sees cycle 0; the plant, the clock, last)
and the recorder (one event stream per service).
"""

from __future__ import annotations

from typing import Literal, get_args

#: Every service, in launch order. ``replay`` is started per run by ``leadthrough replay`` and
#: the position-tracking experiment, never placed on a host by a deploy file.
ServiceName = Literal["recorder", "sensor", "supervisor", "impedance", "position", "operator", "replay", "plant"]
SERVICES: tuple[ServiceName, ...] = get_args(ServiceName)
#: Services a deploy file must place on some host.
REQUIRED: tuple[ServiceName, ...] = ("sensor", "supervisor", "impedance", "position", "plant")
#: Services a deploy file may place on a host.
PLACEABLE: tuple[ServiceName, ...] = tuple(s for s in SERVICES if s != "replay")
