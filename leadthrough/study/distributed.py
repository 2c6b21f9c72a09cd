"""A study run repeated on the distributed system: the same operator, seed and strategy, every
service its own process, Zenoh between them, recorded and measured from the MCAP.

The operator's scenario is written as a YAML file (the operator service plays it), its grip
goes into a copy of the robot file (the FMU's hand spring-damper), the strategy into a copy of
the gains file (``predictive``: ``supervisor.predictive`` on, with the tuned point of
``tuned.json`` as the study runs it) or the run options (``baseline``: ``--supervisor off``),
the FMU's noise seed into ``--seed``. The experiment harness
(:func:`leadthrough.experiments.harness.run_system`) runs it in lockstep, like the paper's
experiments. ``repulsive`` (no service adds the force), ``layer`` and the ``-nolayer``
ablations exist in the study only.

:func:`outcome_from_recording` measures the recording as :func:`~leadthrough.study.simulate.run_one`
measures its run, over the same plant-time window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from leadthrough.experiments import analysis
from leadthrough.experiments.harness import RunResult, run_system
from leadthrough.gains import load_gains
from leadthrough.sandbox import isolated_deploy
from leadthrough.study.sampling import LINKS, OperatorSample, scenario
from leadthrough.study.simulate import RunOutcome
from leadthrough.study.strategies import STRATEGIES, Strategy, strategy_gains
from services.common.deploy import DEFAULT_DEPLOY, load_deploy
from services.common.robot import kappa2, load_robot
from services.runtime.options import ServiceOptions

DISTRIBUTED: tuple[Strategy, ...] = ("baseline", "paper", "predictive")


@dataclass
class DistributedRun:
    """A study run on the distributed system: its recording and the deploy copy it used."""

    run: RunResult
    deploy: Path


def plan_files(s: OperatorSample, strategy: Strategy, work: Path, deploy: Path | str = DEFAULT_DEPLOY) -> Path:
    """Write the scenario, robot and gains copies for ``s`` under ``strategy`` into ``work``; return the deploy copy."""
    if strategy not in STRATEGIES:
        raise ValueError(f"unknown strategy {strategy!r}; strategies are {', '.join(STRATEGIES)}")
    if strategy not in DISTRIBUTED:
        raise ValueError(
            f"strategy {strategy!r} runs in the study only (no service adds its force or switches its "
            f"layer alone); on the distributed system: {', '.join(DISTRIBUTED)}"
        )
    work.mkdir(parents=True, exist_ok=True)
    src = load_deploy(deploy)
    robot = yaml.safe_load(src.robot_path.read_text())
    robot["hand"] = {**robot.get("hand", {}), "stiffness": s.grip_stiffness, "damping": s.grip_damping}
    robot_path = work / "robot.yaml"
    robot_path.write_text(yaml.safe_dump(robot, sort_keys=False))
    gains = yaml.safe_load(src.gains_path.read_text())
    if strategy == "predictive":  # the rules as the study runs them: on, with the tuned point
        pred = strategy_gains("predictive", load_gains(src.gains_path)).supervisor.predictive
        assert pred is not None
        gains["supervisor"]["predictive"] = pred.model_dump(mode="json", by_alias=True)
    gains_path = work / "gains.yaml"
    gains_path.write_text(yaml.safe_dump(gains, sort_keys=False))
    load_gains(gains_path)  # the copy must still be a valid gains file
    sc_path = work / "scenario.yaml"
    sc_path.write_text(yaml.safe_dump(scenario(s).model_dump(mode="json", exclude_none=True), sort_keys=False))
    return isolated_deploy(
        deploy, work, isolate=True, overrides={"robot": str(robot_path.resolve()), "gains": str(gains_path.resolve())}
    )


def run_distributed(
    s: OperatorSample, strategy: Strategy, work: Path, duration: float, deploy: Path | str = DEFAULT_DEPLOY
) -> DistributedRun:
    """Run operator ``s`` under ``strategy`` for ``duration`` [s] of plant time on the distributed system."""
    dep = plan_files(s, strategy, work, deploy)
    q0 = (math.radians(s.q0_deg[0]), math.radians(s.q0_deg[1]))
    opts = ServiceOptions(
        duration=duration,
        record=str(work / "run.mcap"),
        scenario=str(work / "scenario.yaml"),
        seed=s.fmu_seed,
        q0=q0,
        supervisor=strategy != "baseline",
        state_dir=str(work / "state"),
    )
    return DistributedRun(run_system(dep, opts, work / "run.log"), dep)


def outcome_from_recording(
    rec: analysis.Recording,
    s: OperatorSample,
    strategy: Strategy,
    t_end: float,
    kappa_low: float,
    zone_ends_deg: tuple[float, ...],
    kappa_min: float,
    range_ends_deg: tuple[float, float],
) -> RunOutcome:
    """The outcome of a recorded run over plant times ``[0, t_end]`` [s], measured as the study measures."""
    sel = rec.t <= t_end + 1e-9
    q = rec.q[sel]
    kappa = np.array([kappa2(a, LINKS[0], LINKS[1]) for a in q[:, 1]])
    max_abs = np.max(np.abs(q), axis=0)
    return RunOutcome.measured(
        s,
        strategy,
        min_kappa=float(kappa.min()),
        max_abs=(float(max_abs[0]), float(max_abs[1])),
        peak_force=float(np.max(np.hypot(rec.contact[sel, 0], rec.contact[sel, 1]))),
        end_stop=bool(rec.end_stop[sel].any()),
        reacted=False,  # the operator's reactions are in the log, not the recording
        time=float(rec.t[sel][-1]),
        kappa_low=kappa_low,
        ends=tuple(math.radians(a) for a in zone_ends_deg),
        kappa_min=kappa_min,
        safety_stops=analysis.safety_stops(rec),
        to_end=(
            math.radians(range_ends_deg[0]) - float(max_abs[0]),
            math.radians(range_ends_deg[1]) - float(max_abs[1]),
        ),
    )


def agree(mine: RunOutcome, theirs: RunOutcome) -> bool:
    """Same outcome: crossing (kappa and joints) and end-stop contact equal, the peak hand force
    within 1 % (or 0.05 N)."""
    same = (mine.crossed_kappa, mine.crossed_joint, mine.end_stop) == (
        theirs.crossed_kappa,
        theirs.crossed_joint,
        theirs.end_stop,
    )
    return same and abs(mine.peak_force - theirs.peak_force) <= max(0.01 * mine.peak_force, 0.05)


def verify(
    outcomes: list[RunOutcome], seed: int, k: int, out: Path, deploy: Path | str = DEFAULT_DEPLOY
) -> dict[str, Any]:
    """Repeat ``k`` of the study's runs (drawn by ``seed`` among the strategies the services can
    run) on the distributed system; per run both outcomes and whether they agree."""
    from leadthrough.study.sampling import draw

    pool = [o for o in outcomes if o.strategy in DISTRIBUTED]
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5EED]))
    pick = sorted(rng.choice(len(pool), size=min(k, len(pool)), replace=False).tolist()) if pool else []
    dep = load_deploy(deploy)
    g = load_gains(dep.gains_path)
    joints = load_robot(dep.robot_path).joints
    ends = (  # each joint's nearer range end [deg] (the study measures |q|)
        min(abs(joints[0].range_deg[0]), abs(joints[0].range_deg[1])),
        min(abs(joints[1].range_deg[0]), abs(joints[1].range_deg[1])),
    )
    cases = []
    for i in pick:
        mine = pool[i]
        s = draw(seed, mine.index)
        work = out / f"{mine.index}-{mine.strategy}"
        res = run_distributed(s, mine.strategy, work, mine.time + 0.2, deploy)
        rec = analysis.load_recording(res.run.mcap)
        theirs = outcome_from_recording(
            rec,
            s,
            mine.strategy,
            mine.time,
            g.supervisor.kappa_bands()[0],
            g.supervisor.zone_ends_deg(),
            g.impedance.safety.kappa_min,
            ends,
        )
        cases.append(
            {
                "index": mine.index,
                "strategy": mine.strategy,
                "agree": agree(mine, theirs),
                "in_process": mine.to_dict(),
                "distributed": theirs.to_dict(),
                "wall_s": round(res.run.wall, 1),
            }
        )
    return {"runs": len(cases), "agree": sum(c["agree"] for c in cases), "cases": cases}
