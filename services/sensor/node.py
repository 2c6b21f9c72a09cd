"""Sensor node: PlantState k (raw tool-frame force) -> ForceSample k (base frame, tared, filtered).

The bias found by taring is saved in the run's state folder, so a sensor service restarted
while the operator grips the handle (and so cannot tare) carries on with it.
"""

from __future__ import annotations

import json
from pathlib import Path

from contracts import ForceSample, PlantState
from services.runtime.node import Node
from services.runtime.options import ServiceOptions
from services.sensor.core import ForceProcessor, SensorConfig


def serve(node: Node, opts: ServiceOptions) -> None:
    """Serve until shut down."""
    k = node.keys
    d = node.deploy.deploy
    every = round(d.rates.plant / d.rates.sensor)
    dt = every / d.rates.plant
    proc = ForceProcessor(node.gains("sensor", SensorConfig), node.robot.force_sensor.range)
    bias_file = Path(opts.state_dir) / f"{node.robot.name}-force-bias.json"
    saved = _load_bias(bias_file)
    node.subscribe(k.plant_state, PlantState)
    invalid = 0
    while node.running:
        item = node.next(0.1)
        if item is None or not isinstance(item[1], PlantState):
            continue
        st = item[1]
        if st.seq % every:
            continue
        if not proc.tared and st.status.enabling and saved is not None:
            proc.set_bias(saved)
            node.log(f"handle held at start: using the saved bias {saved} N")
        was_tared = proc.tared
        out = proc.step(st.force_raw, tuple(st.q), dt, held=st.status.enabling)
        if proc.tared and not was_tared:
            _save_bias(bias_file, proc.bias)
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


def _load_bias(path: Path) -> tuple[float, float] | None:
    try:
        b = json.loads(path.read_text())["bias"]
        return float(b[0]), float(b[1])
    except (OSError, ValueError, KeyError, IndexError, TypeError):
        return None


def _save_bias(path: Path, bias: tuple[float, float]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"bias": list(bias)}))
    tmp.replace(path)
