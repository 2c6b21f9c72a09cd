"""Sensor node: PlantState k (raw tool-frame force) -> ForceSample k (base frame, tared, filtered)."""

from __future__ import annotations

from contracts import ForceSample, PlantState
from services.options import RunOptions
from services.runtime import Node
from services.sensor.core import ForceProcessor


def run(node: Node, opts: RunOptions) -> None:
    """Serve until shut down."""
    k = node.keys
    d = node.deploy.deploy
    every = round(d.rates.plant / d.rates.sensor)
    dt = every / d.rates.plant
    proc = ForceProcessor(node.gains.sensor, node.robot.force_sensor.range)
    node.subscribe(k.plant_state, PlantState)
    invalid = 0
    while node.running:
        item = node.next(0.1)
        if item is None or not isinstance(item[1], PlantState):
            continue
        st = item[1]
        if st.seq % every:
            continue
        out = proc.step(st.force_raw, tuple(st.q), dt)
        node.publish(
            k.force, ForceSample(seq=st.seq, time=st.time, force=out.force, valid=out.valid, taring=out.taring)
        )
        if not out.valid:
            invalid += 1
            if invalid == 1 or invalid % 1000 == 0:
                node.event(
                    "invalid_input",
                    seq=st.seq,
                    t=st.time,
                    detail=f"force reading {st.force_raw} invalid ({invalid} so far)",
                )
