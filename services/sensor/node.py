"""Sensor node: PlantState at each chain tick (raw tool-frame force) -> ForceSample (base frame,
tared, filtered), carrying the pose and switch state it was measured at.

The bias found by taring is saved in the run's state folder, so a sensor service restarted
while the operator grips the handle (and so cannot tare) carries on with it. A tare that
cannot finish because the handle is held says so: an Event (again every ``TARE_NAG`` s) and
``taring`` in every sample, so the enabling switch is not honoured until the tare is done.
"""

from __future__ import annotations

import json
from pathlib import Path

from contracts import ForceSample
from services.runtime.node import Node
from services.runtime.options import ServiceOptions
from services.sensor.core import ForceProcessor, SensorConfig

TARE_NAG = 2.0  # s of plant time between two "cannot tare" Events


def serve(node: Node, opts: ServiceOptions) -> None:
    """Serve until shut down."""
    rates = node.deploy.deploy.rates
    dt = rates.chain_period
    proc = ForceProcessor(node.gains("sensor", SensorConfig), node.robot.force_sensor.range)
    bias_file = Path(opts.state_dir) / f"{node.robot.name}-force-bias.json"
    saved = _load_bias(bias_file)
    state = node.input("plant/state/chain")
    invalid = 0
    nag_at = 0.0
    while node.running:
        st = node.next(state, 0.1, latest=node.realtime)
        if st is None:
            continue
        held = st.status.enabling
        if not proc.tared and held and saved is not None:
            proc.set_bias(saved)
            node.log(f"handle held at start: using the saved bias {saved} N")
        was_tared = proc.tared
        out = proc.step(st.force_raw, tuple(st.q), dt, held=held)
        if proc.tared and not was_tared:
            _save_bias(bias_file, proc.bias)
            node.event("started", seq=st.seq, t=st.time, detail=f"force sensor tared: bias {proc.bias} N")
        elif out.taring and held and st.time >= nag_at:
            nag_at = st.time + TARE_NAG
            node.event("fault", seq=st.seq, t=st.time, detail="cannot tare: the handle is held; release it to tare")
        node.publish(
            "sensor/force",
            ForceSample(
                seq=st.seq,
                time=st.time,
                force=out.force,
                valid=out.valid,
                taring=out.taring,
                q=list(st.q),
                enabling=held,
                # the position controller holding the arm (late setpoints) counts as not
                # engaged: the impedance re-anchors on the measured pose, so guiding resumes
                # from where the arm is held, without a jump
                engaged=st.status.enabled and not st.status.brake and not st.applied.holding,
            ),
        )
        if not out.valid and not out.taring:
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
