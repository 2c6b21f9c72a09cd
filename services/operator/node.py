"""Operator node (FMU plant only): PlantState k -> HandCommand k from a scenario file.

The operator feels the plant's ground-truth contact force and sees the tool point (both in
``PlantState.truth``); each reaction of a reactive operator is logged on stderr.
"""

from __future__ import annotations

from contracts import HandCommand, PlantState
from services.common.robot import fk2
from services.operator.core import DEFAULT_SCENARIO, Operator, load_scenario, resolve_scenario
from services.runtime.node import Node
from services.runtime.options import ServiceOptions


def serve(node: Node, opts: ServiceOptions) -> None:
    """Serve until shut down."""
    k = node.keys
    scenario = load_scenario(resolve_scenario(opts.scenario) if opts.scenario else DEFAULT_SCENARIO)
    l1, l2 = node.robot.links[0].length, node.robot.links[1].length
    op = Operator(scenario, (l1, l2))
    node.log(f"scenario {scenario.name} ({scenario.behaviour}, {len(op.moves)} moves)")
    node.subscribe(k.plant_state, PlantState)
    reported = 0
    while node.running:
        item = node.next(0.1)
        if item is None or not isinstance(item[1], PlantState):
            continue
        st = item[1]
        if st.truth is not None:
            tool, felt = st.truth.ee, st.truth.contact_force
        else:
            tool, felt = fk2(st.q[0], st.q[1], l1, l2), (0.0, 0.0)
        out = op.step(st.time, tool, felt)
        node.publish(
            k.hand,
            HandCommand(seq=st.seq, time=st.time, anchor=out.anchor, anchor_velocity=out.velocity, engaged=out.engaged),
        )
        for r in op.reactions[reported:]:
            node.log(f"t={r.t:.3f} s move {r.move}: {r.reason}: backing off at ({r.tool[0]:.3f}, {r.tool[1]:.3f}) m")
        reported = len(op.reactions)
