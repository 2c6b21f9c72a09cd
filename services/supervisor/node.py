"""Supervisor node: PlantState at each chain tick -> DampingCommand, plus an Event per zone entry or exit.

The command is built from the core's output without validating it again
(:func:`services.common.reply.reply`, with the run's epoch, so publishing copies nothing): the
core bounds every figure, and each receiver validates the message on decode.
"""

from __future__ import annotations

from contracts import DampingCommand
from services.common.reply import reply
from services.runtime.node import Node
from services.runtime.options import ServiceOptions
from services.supervisor.core import Supervisor, SupervisorConfig


def serve(node: Node, opts: ServiceOptions) -> None:
    """Serve until shut down."""
    cfg = node.gains("supervisor", SupervisorConfig)
    node.require_joints("supervisor.joints", len(cfg.joints))
    sup = Supervisor(cfg, (node.robot.links[0].length, node.robot.links[1].length))
    state = node.input("plant/state/chain")
    while node.running:
        st = node.next(state, 0.1, latest=node.realtime)
        if st is None:
            continue
        out = sup.step(tuple(st.q), st.time)  # the time feeds the predictive rules' rate estimate
        command = reply(
            DampingCommand,
            node.run.epoch,
            st,
            kappa=min(max(out.kappa, 0.0), 1.0),
            b_c=out.b_c,
            b_j=list(out.b_j),
            singular_zone=out.singular_zone,
            joint_zones=list(out.joint_zones),
        )
        node.publish("supervisor/damping", command)
        for e in out.events:
            node.event("zone_entered" if e.entered else "zone_left", seq=st.seq, t=st.time, zone=e.zone, value=e.value)
