"""Operator node (FMU plant only): PlantState k -> HandCommand k from a scenario file."""

from __future__ import annotations

from contracts import HandCommand, PlantState
from services.common.robot import fk2
from services.operator.core import DEFAULT_SCENARIO, ScriptedOperator, load_scenario
from services.options import RunOptions
from services.runtime import Node


def run(node: Node, opts: RunOptions) -> None:
    """Serve until shut down."""
    k = node.keys
    op = ScriptedOperator(load_scenario(opts.scenario or DEFAULT_SCENARIO))
    l1, l2 = node.robot.links[0].length, node.robot.links[1].length
    node.subscribe(k.plant_state, PlantState)
    while node.running:
        item = node.next(0.1)
        if item is None or not isinstance(item[1], PlantState):
            continue
        st = item[1]
        out = op.step(st.time, fk2(st.q[0], st.q[1], l1, l2))
        node.publish(
            k.hand,
            HandCommand(seq=st.seq, time=st.time, anchor=out.anchor, anchor_velocity=out.velocity, engaged=out.engaged),
        )
