"""Position node: PlantState k from the bus -> MotorCommand k on the bus, at the servo rate.

The servo round trip is plant -> position -> plant; the hand-guiding chain runs beside it at
its own rate. The control law (setpoint selection, the 1 kHz reference, the heartbeat latch,
holding on stale setpoints) is :class:`~services.position.loop.PositionLoop`, on the pure
cores of :mod:`services.position.core`. This service runs with ``servo: process`` (the
deploy model's default); with ``servo: in_plant`` (what the shipped deploy files say) the
plant's process runs the same loop and this service is not started.
"""

from __future__ import annotations

from services.position.loop import PositionLoop
from services.runtime.node import Node
from services.runtime.options import ServiceOptions


def serve(node: Node, opts: ServiceOptions) -> None:
    """Serve until shut down: each state from the bus in, its command out."""
    loop = PositionLoop(node, opts)
    state = node.input("plant/state/*", keep=4)
    while node.running:
        st = node.next(state, 0.1, latest=node.realtime)
        if st is not None:
            node.publish("position/command", loop.step(st))
