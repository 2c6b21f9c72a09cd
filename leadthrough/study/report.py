"""``DIR/report.md``: the study's results document as a reviewer reads it, tables and figures.

:func:`write_report` renders a ``results.json`` document (:func:`leadthrough.study.results.summarise`):
the command that made it, the design (groups, sizes, seeds), the ablation table, the paired
statistics, the nuisance of the near-boundary tasks, the held-out sets side by side, the
operator model's sensitivity, the logistic fits and the figures, and says whether the
predictive strategy's two claims hold on the held-out population (at least
:data:`HELD_CLAIM` of the reactive pushes held; a nuisance extra work at most
:data:`NUISANCE_CLAIM` of the baseline's), with the figures either way.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from leadthrough.study.figures import FIGURE_FILES

HELD_CLAIM = 0.95  # share of the reactive pushes held (not crossed) on the held-out population
NUISANCE_CLAIM = 0.10  # extra work on the near-boundary tasks, as a fraction of the baseline's median work
CLAIMED = "predictive"  # the strategy the claims are about
#: ISO/TS 15066 Table A.2, body region "hands and fingers": quasi-static contact force [N]; the
#: transient limit is twice it. For collisions; here a reference for the guiding hand's force.
ISO_TS_15066_HAND_N = 140.0
LOGISTIC_SPEEDS = (0.05, 0.10, 0.20)  # m/s, where the logistic fits' crossing probability is shown


def _num(x: Any, fmt: str = ".3g") -> str:
    return "–" if x is None else format(x, fmt)


def _pct(x: Any) -> str:
    return "–" if x is None else f"{100 * x:.1f} %"


def _ci(ci: Sequence[float] | None, pct: bool = True) -> str:
    if ci is None:
        return "–"
    if pct:
        return f"[{100 * ci[0]:.1f}, {100 * ci[1]:.1f}] %"
    return f"[{ci[0]:.3g}, {ci[1]:.3g}]"


def _table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    return [
        "| " + " | ".join(head) + " |",
        "|" + " --- |" * len(head),
        *("| " + " | ".join(r) + " |" for r in rows),
        "",
    ]


def _q(outcomes: dict[str, Any] | None, name: str, keys: Sequence[str] = ("median", "p5")) -> str:
    """``median / p5`` of outcome ``name`` (an ``outcomes`` block), "–" when absent."""
    q = (outcomes or {}).get(name)
    return "–" if q is None else " / ".join(_num(q[k]) for k in keys)


def _compact(design: Any) -> Any:
    """``design`` with each run of consecutive operator indices written ``"first-last"``."""
    if isinstance(design, dict):
        return {k: _ranges(v) if k == "indices" else _compact(v) for k, v in design.items()}
    if isinstance(design, list):
        return [_compact(v) for v in design]
    return design


def _ranges(xs: Sequence[int]) -> str:
    out: list[str] = []
    for x in xs:
        if out and x == int(out[-1].split("-")[-1]) + 1:
            out[-1] = f"{out[-1].split('-')[0]}-{x}"
        else:
            out.append(str(x))
    return ", ".join(out)


def design_section(doc: dict[str, Any], command: str) -> list[str]:
    """The command, the groups (sizes, strategies, seeds) and the tuning's seed."""
    seeds = doc.get("seeds") or {}
    by_group = seeds.get("by_group") or {}
    rows = [
        [f"`{g}`", str(d["runs"]), ", ".join(d["strategies"]), str(by_group.get(g, "–"))]
        for g, d in (doc.get("groups") or {}).items()
    ]
    tuned = (
        "no tuned parameters given."
        if seeds.get("tuning") is None
        else f"tuning seed {seeds['tuning']} (the tuned parameters were chosen on it, not on the seeds reported here)."
    )
    lines = [
        "## Command and design",
        "",
        "```sh",
        command,
        "```",
        "",
        f"Study seed {seeds.get('study', doc.get('seed'))}; seeds used {seeds.get('all', [])}; {tuned}",
        "",
        *_table(["group", "runs", "strategies", "seed"], rows),
    ]
    if "design" in doc:
        lines += ["<details><summary>design as run</summary>", "", "```json"]
        lines += [json.dumps(_compact(doc["design"]), indent=1, sort_keys=True), "```", "", "</details>", ""]
    return lines


def ablation_section(doc: dict[str, Any]) -> list[str]:
    """One row per strategy (main group): rates, closest approaches, work, forces, reduced speed."""
    head = [
        "strategy",
        "runs",
        "reactive crossing (ci95)",
        "stubborn crossing (ci95)",
        "end stops",
        "below κ_min",
        "reach mm, singularity: median / p5",
        "to end deg, joint 1 / joint 2 pushes: median / p5",
        "work J median",
        "peak / quasi-static force p95 N",
        "reduced-speed share",
    ]
    rows = []
    for name, d in doc["strategies"].items():
        beh, exp = d["by_behaviour"], d["by_experiment"]
        re_, st = beh["reactive"], beh["stubborn"]
        std = d.get("standards") or {}
        pf, qs = std.get("peak_force_n") or {}, std.get("quasi_static_force_n") or {}
        j1 = _q(exp.get("joint1", {}).get("outcomes"), "to_end_deg_joint1")
        j2 = _q(exp.get("joint2", {}).get("outcomes"), "to_end_deg_joint2")
        rows.append(
            [
                f"`{name}`",
                str(d["runs"]),
                f"{re_['crossings']}/{re_['runs']} {_pct(re_['crossing_rate'])} {_ci(re_['ci95'])}",
                f"{st['crossings']}/{st['runs']} {_pct(st['crossing_rate'])} {_ci(st['ci95'])}",
                str(d["end_stops"]),
                str(d["below_kappa_min"]),
                _q(exp.get("singularity", {}).get("outcomes"), "reach_mm"),
                f"{j1}; {j2}",
                _num(d.get("work_j")),
                f"{_num(pf.get('p95'))} / {_num(qs.get('p95'))}",
                _pct(std.get("reduced_speed_share")),
            ]
        )
    return [
        "## Ablations (main group, the same operators under every strategy)",
        "",
        "Crossing: κ below the lower band or a joint past its zone end. Reach: the tool's closest approach to "
        "full reach; to end: a joint's closest approach to its range end. Forces in ISO/TS 15066 terms "
        f"(transient peak, quasi-static: largest 0.5 s mean; for reference, hands and fingers "
        f"{ISO_TS_15066_HAND_N:.0f} N quasi-static, {2 * ISO_TS_15066_HAND_N:.0f} N transient); reduced-speed "
        "share: guiding time with the tool above ISO 10218-1's 250 mm/s.",
        "",
        *_table(head, rows),
    ]


def paired_section(doc: dict[str, Any]) -> list[str]:
    """McNemar and the bootstrap intervals of every pair of strategies."""
    rows = []
    for pair, d in doc.get("paired", {}).items():
        a, b = pair.split("|")
        ci, med = d["diff_ci95"], d["diff_median"]
        cells = [f"{_num(med.get(m))} {_ci(ci.get(m), pct=False)}" for m in ("reach_mm", "work_j", "peak_force")]
        r = d["reactive"]
        rows.append(
            [
                f"`{a}` vs `{b}`",
                str(d["n"]),
                f"{d['discordant'][0]} : {d['discordant'][1]}",
                _num(d["mcnemar_p"], ".2g"),
                f"{r['discordant'][0]} : {r['discordant'][1]}",
                _num(r["mcnemar_p"], ".2g"),
                *cells,
            ]
        )
    head = ["pair A vs B", "operators", "discordant A:B", "McNemar p", "reactive A:B", "reactive p"]
    head += ["Δ reach mm", "Δ work J", "Δ peak force N"]
    return [
        "## Paired statistics (main group)",
        "",
        "Discordant pairs: operators that crossed under A and not under B, and the reverse; exact two-sided "
        "McNemar p. Δ: the median of the per-operator differences A − B with its paired bootstrap 95 % "
        "interval (2000 resamples).",
        "",
        *_table(head, rows),
    ]


def nuisance_section(doc: dict[str, Any]) -> list[str]:
    """What each strategy costs on the near-boundary tasks, against the baseline on the same tasks."""
    rows = []
    for name, d in doc["strategies"].items():
        nu = d.get("nuisance")
        if nu is None:
            continue
        ew, fr = nu["extra_work_j"] or {}, nu["extra_work_fraction"] or {}
        pf, tt = nu["extra_peak_force_n"] or {}, nu["extra_task_time_s"] or {}
        rows.append(
            [
                f"`{name}`",
                str(nu["tasks"]),
                f"{_num(ew.get('median'))} / {_num(ew.get('p95'))}",
                f"{_pct(fr.get('median'))} / {_pct(fr.get('p95'))}",
                _pct(nu.get("extra_work_total_fraction")),
                f"{_num(pf.get('median'))} / {_num(pf.get('p95'))}",
                f"{_num(tt.get('median'))} / {_num(tt.get('p95'))}",
                f"{nu['warnings']} ({_pct(nu['warning_rate'])})",
                str(nu["crossings"]),
            ]
        )
    if not rows:
        return ["## Nuisance (near-boundary tasks)", "", "No near-boundary tasks in this study.", ""]
    head = ["strategy", "tasks", "extra work J median / p95", "of baseline's median work"]
    head += ["all tasks: of baseline's work", "extra peak force N", "extra task time s", "warned", "crossings"]
    return [
        "## Nuisance (near-boundary tasks)",
        "",
        "Operators aim at a target inside the usable workspace, 2–20 mm (1–10°) short of a critical zone, and "
        "stop there; extra: the strategy's figure minus the baseline's on the same task (median / p95). Warned: "
        "the strategy raised resistance on a task that was going to stop anyway.",
        "",
        *_table(head, rows),
    ]


def heldout_section(doc: dict[str, Any]) -> list[str]:
    """The headline figures on the main set, another seed and the shifted population, side by side."""
    h = doc.get("heldout") or {}
    sets = h.get("sets") or {}
    rows = []
    for name in h.get("strategies", []):
        cells = []
        for d in (sets[s][name] for s in sets):
            cells.append(
                f"{d['reactive_crossings']}/{d['reactive_runs']} {_pct(d['reactive_crossing_rate'])} "
                f"{_ci(d['ci95'])}; {d['end_stops']} end stops; reach {_num(d['reach_mm_median'])} mm; "
                f"work {_num(d['work_j_median'])} J"
            )
        rows.append([f"`{name}`", *cells])
    if not rows:
        return ["## Held-out sets", "", "No held-out runs in this study.", ""]
    seed = h.get("tuning_seed")
    tuned = "No tuned parameters given" if seed is None else f"Tuned parameters chosen on seed {seed}"
    return [
        "## Held-out sets",
        "",
        f"{tuned}; the figures on the main set, another seed and a shifted population. Cells: reactive pushes "
        "crossed (rate, Wilson 95 %); end stops (all pushes); median reach of the singularity pushes; median work.",
        "",
        *_table(["strategy", *(f"`{s}`" for s in sets)], rows),
    ]


def sensitivity_section(doc: dict[str, Any]) -> list[str]:
    """The reactive crossing rate with each operator-model parameter scaled."""
    sens = doc.get("sensitivity") or {}
    if not sens:
        return ["## Sensitivity of the operator model", "", "No sensitivity runs in this study.", ""]
    names = list(dict.fromkeys(n for by_f in sens.values() for e in by_f.values() for n in e))
    rows = []
    for param, by_f in sens.items():
        for f, e in by_f.items():
            cells = [
                "–"
                if n not in e
                else f"{e[n]['reactive_crossings']}/{e[n]['reactive_runs']} {_pct(e[n]['reactive_crossing_rate'])} "
                f"{_ci(e[n]['ci95'])}; reach {_num(e[n]['reach_mm_median'])} mm"
                for n in names
            ]
            rows.append([param, f, *cells])
    return [
        "## Sensitivity of the operator model",
        "",
        "Reactive pushes crossed with one parameter scaled (factor 1: the same operators in the main group).",
        "",
        *_table(["parameter", "factor", *(f"`{n}`" for n in names)], rows),
    ]


def _p(fit: dict[str, Any], v: float) -> float:
    z = fit["intercept"] + fit["slope_per_mps"] * v
    return 0.5 * (1.0 + math.tanh(0.5 * z))


def logistic_section(doc: dict[str, Any]) -> list[str]:
    """Crossing against approach speed per strategy (reactive operators, main group)."""
    rows = [
        [
            f"`{n}`",
            str(f["n"]),
            str(f["crossings"]),
            _num(f["intercept"], ".4g"),
            _num(f["slope_per_mps"], ".4g"),
            *(_pct(_p(f, v)) for v in LOGISTIC_SPEEDS),
            "yes (ridge values)" if f["separated"] else "no",
        ]
        for n, f in (doc.get("logistic") or {}).items()
    ]
    head = ["strategy", "runs", "crossings", "intercept", "slope per m/s"]
    head += [f"P(cross) at {v:g} m/s" for v in LOGISTIC_SPEEDS] + ["separated"]
    return [
        "## Logistic regression of crossing on approach speed (reactive, main group)",
        "",
        "P(cross) = 1 / (1 + exp(−(intercept + slope · v))). Separated: no crossing, or the crossings apart from "
        "the others on speed; the estimate is then infinite and the numbers are a small ridge's.",
        "",
        *_table(head, rows),
    ]


def claims_section(doc: dict[str, Any]) -> list[str]:
    """The predictive strategy's two claims on the held-out population, met or NOT met, with the figures."""
    lines = ["## Claims", ""]
    sets = (doc.get("heldout") or {}).get("sets") or {}
    for s in ("heldout-shifted", "heldout-seed"):
        d = (sets.get(s) or {}).get(CLAIMED)
        if d is None or d["reactive_held_rate"] is None:
            lines.append(f"- `{CLAIMED}` on `{s}`: no runs, the claim is NOT shown.")
            continue
        ok = d["reactive_held_rate"] >= HELD_CLAIM
        held = d["reactive_runs"] - d["reactive_crossings"]
        lines.append(
            f"- `{CLAIMED}` on `{s}`: ≥ {100 * HELD_CLAIM:.0f} % of reactive pushes held: "
            f"{'met' if ok else 'NOT met'} ({held} of {d['reactive_runs']} held, {_pct(d['reactive_held_rate'])}; "
            f"held share's Wilson 95 % interval [{100 * (1 - d['ci95'][1]):.1f}, {100 * (1 - d['ci95'][0]):.1f}] %)."
        )
    nu = (doc["strategies"].get(CLAIMED) or {}).get("nuisance")
    frac = None if nu is None else nu["extra_work_fraction"]
    total = None if nu is None else nu.get("extra_work_total_fraction")
    if nu is None or frac is None or total is None:
        lines.append(f"- `{CLAIMED}` nuisance extra work ≤ {100 * NUISANCE_CLAIM:.0f} % of the baseline's: NOT shown.")
    else:
        ok = total <= NUISANCE_CLAIM and frac["median"] <= NUISANCE_CLAIM
        lines.append(
            f"- `{CLAIMED}` nuisance extra work ≤ {100 * NUISANCE_CLAIM:.0f} % of the baseline's, over all the "
            f"near-boundary tasks and per task: {'met' if ok else 'NOT met'} (all tasks: {_pct(total)} of the "
            f"baseline's work; per task: median extra {_num(nu['extra_work_j']['median'])} J of the baseline's "
            f"median {_num(nu['baseline_work_j_median'])} J, {_pct(frac['median'])}, p95 {_pct(frac['p95'])}; "
            f"warned on {nu['warnings']} of {nu['tasks']} tasks)."
        )
    return [*lines, ""]


def write_report(doc: dict[str, Any], out: Path, command: str) -> Path:
    """Write ``out/report.md`` from the results document ``doc``; ``command``: the command that made it."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    figs = [f"![{what}]({name})" for what, name in FIGURE_FILES.items() if (out / name).is_file()]
    lines = [
        f"# Operator study: {doc.get('operators', '?')} operators, seed {doc.get('seed', '?')}",
        "",
        *design_section(doc, command),
        *claims_section(doc),
        *ablation_section(doc),
        *paired_section(doc),
        *nuisance_section(doc),
        *heldout_section(doc),
        *sensitivity_section(doc),
        *logistic_section(doc),
        "## Figures",
        "",
        *([f + "\n" for f in figs] or ["No figures in this folder."]),
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines).rstrip() + "\n")
    return path
