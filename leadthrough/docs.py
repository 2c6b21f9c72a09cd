"""Regenerate the generated blocks of README.md and docs/*.md (``make docs``).

A generated block sits between ``<!-- generated:NAME -->`` and ``<!-- /generated:NAME -->``; its
first line inside names the command that writes it. Every block is derived from committed files:
the configuration models (their fields, types, defaults, docstrings and comments), the message
graph (``contracts/graph.py``) and the demo's and the study's summaries in ``docs/data/``. Running
it twice changes nothing the second time.

    python -m leadthrough.docs                     # rewrite every stale block
    python -m leadthrough.docs --check             # exit 1 naming each stale file, write nothing
    python -m leadthrough.docs --from-demo out/demo    # take a demo's summary.json and figures
    python -m leadthrough.docs --from-study out/study  # take a study's results.json and figures
"""

from __future__ import annotations

import argparse
import ast
import inspect
import json
import re
import shutil
import subprocess
import sys
import textwrap
import types
import typing
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

from pydantic import BaseModel
from pydantic.fields import FieldInfo

from contracts.graph import SERVICES, TOPICS
from leadthrough.gains import Gains
from services.common.deploy import Deploy
from services.common.robot import RobotConfig

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "docs" / "data"
DEMO_SUMMARY = DATA / "demo-summary.json"
STUDY_SUMMARY = DATA / "study-summary.json"

#: A generated block: its opening marker, body and closing marker.
BLOCK = re.compile(r"<!-- generated:(?P<name>[\w.-]+) -->\n(?P<body>.*?)<!-- /generated:(?P=name) -->", re.S)
#: The first line inside every block.
HEADER = "<!-- written by `make docs` (python -m leadthrough.docs){source}: edit the source, not this block -->"


def _load(path: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    return data


# ------------------------------------------------------------------ configuration reference


def _doc(cls: type) -> str:
    """A class's docstring as one paragraph, Sphinx roles dropped ("" without one)."""
    text = " ".join((inspect.getdoc(cls) or "").split())
    return re.sub(r":\w+:`~?([^`]+)`", r"``\1``", text)


def _comments(model: type[BaseModel]) -> dict[str, str]:
    """The comment text beside each field of ``model``'s class body: the comment lines right above
    the field's line and a comment at the end of it."""
    try:
        lines, _ = inspect.getsourcelines(model)
    except (OSError, TypeError):
        return {}
    tree = ast.parse(textwrap.dedent("".join(lines)))
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    out: dict[str, str] = {}
    for node in body:
        if not (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)):
            continue
        above: list[str] = []
        k = node.lineno - 2
        while k >= 0 and lines[k].strip().startswith("#"):
            above.insert(0, lines[k].strip().lstrip("#:").strip().removeprefix("* "))
            k -= 1
        end = lines[(node.end_lineno or node.lineno) - 1]
        trailing = end.split("  # ", 1)[1].strip() if "  # " in end else ""
        text = " ".join(t for t in (*above, trailing) if t)
        if text:
            out[node.target.id] = text
    return out


#: One ````key``:`` entry of a class docstring (also ````a`` and ``b``:`` and ````key`` [unit]:``).
_DOC_KEY = re.compile(r"((?:``[\w.\[\]]+``(?:\s*,\s*|\s+and\s+)?)+)\s*(\[[^\]]*\])?:\s")


def _from_docstring(doc: str, key: str) -> str:
    """The text after ````key``:`` in a class docstring, up to the next such entry or sentence end."""
    hits = list(_DOC_KEY.finditer(doc))
    for i, m in enumerate(hits):
        if f"``{key}``" not in m.group(1):
            continue
        end = hits[i + 1].start() if i + 1 < len(hits) else len(doc)
        text = re.split(r"\.\s|\.$", doc[m.end() : end], maxsplit=1)[0].strip().rstrip(";,").strip()
        return f"{m.group(2)} {text}" if m.group(2) else text
    return ""


def _bound(meta: Sequence[object]) -> str:
    """The numeric bounds in a field's metadata, e.g. ``> 0, ≤ 1e+04``."""
    out = []
    for c in meta:
        for attr, sym in (("gt", ">"), ("ge", "≥"), ("lt", "<"), ("le", "≤"), ("min_length", "length ≥")):
            v = getattr(c, attr, None)
            if v is not None:
                out.append(f"{sym} {v:g}" if isinstance(v, float) else f"{sym} {v}")
        pattern = getattr(c, "pattern", None)
        if pattern:
            out.append(f"matches `{pattern}`")
    return ", ".join(out)


def _type(t: object) -> str:
    """A readable name of a field's type (``float > 0``, ``list of JointGains``, ``"fmu" or "board"``)."""
    origin, args = typing.get_origin(t), typing.get_args(t)
    if origin is typing.Annotated:
        inner, bound = _type(args[0]), _bound([a for m in args[1:] for a in getattr(m, "metadata", [m])])
        return f"{inner} {bound}".strip()
    if origin is typing.Literal:
        return " or ".join(json.dumps(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        return " or ".join("null" if a is type(None) else _type(a) for a in args)
    if origin is list or origin is tuple:
        return f"list of {_type(args[0])}" if args else "list"
    if origin is dict:
        return f"map {_type(args[0])} → {_type(args[1])}"
    return getattr(t, "__name__", str(t))


def _default(field: FieldInfo) -> str:
    """A field's default as YAML would spell it; ``required`` without one."""
    if field.is_required():
        return "required"
    value = field.get_default(call_default_factory=True)
    if isinstance(value, BaseModel):
        return "see below"
    return json.dumps(value, default=str) if not isinstance(value, float) else f"{value:g}"


def _models_in(t: object) -> list[tuple[str, type[BaseModel]]]:
    """The models nested in a field's type, with the path suffix each is reached by."""
    if isinstance(t, type) and issubclass(t, BaseModel):
        return [("", t)]
    origin, args = typing.get_origin(t), typing.get_args(t)
    if origin is list or origin is tuple:
        return [("[i]" + s, m) for s, m in _models_in(args[0])] if args else []
    if origin is dict:
        return [(".<name>" + s, m) for s, m in _models_in(args[1])]
    if origin is typing.Annotated:
        return _models_in(args[0])
    return [hit for a in args for hit in _models_in(a)]


def _cell(text: str) -> str:
    """``text`` safe inside a Markdown table cell."""
    return text.replace("|", "\\|").replace("\n", " ") or "—"


def _walk(model: type[BaseModel], path: str, seen: dict[type[BaseModel], list[str]]) -> None:
    """Collect every model reachable from ``model`` with the key paths it is found at, in order."""
    seen.setdefault(model, []).append(path)
    if len(seen[model]) > 1:
        return
    for name, field in model.model_fields.items():
        for suffix, sub in _models_in(field.annotation):
            _walk(sub, f"{path}.{name}{suffix}" if path else f"{name}{suffix}", seen)


def model_reference(root: type[BaseModel], file: str) -> str:
    """A Markdown reference of the YAML file validated by ``root``: one table per model (key,
    type, default, description from the Field, the comments beside the field or the class
    docstring's ````key``:`` text; "—" where none says)."""
    seen: dict[type[BaseModel], list[str]] = {}
    _walk(root, "", seen)
    parts: list[str] = []
    for model, paths in seen.items():
        where = ", ".join(f"`{p}`" for p in paths) if paths != [""] else f"the top level of {file}"
        doc, comments = _doc(model), _comments(model)
        parts.append(f"**{where}** (`{model.__name__}`): {doc or '—'}\n")
        parts.append("| key | type | default | description |\n| --- | --- | --- | --- |")
        for name, field in model.model_fields.items():
            text = field.description or comments.get(name) or _from_docstring(doc, name)
            row = (f"`{name}`", _type(field.annotation) + (f" {_bound(field.metadata)}" if field.metadata else ""))
            parts.append(f"| {row[0]} | {_cell(row[1].strip())} | {_cell(_default(field))} | {_cell(text)} |")
        parts.append("")
    return "\n".join(parts)


def deploy_reference() -> str:
    """The deploy file's keys (``services/common/deploy.py`` ``Deploy``)."""
    return model_reference(Deploy, "a deploy file")


def gains_reference() -> str:
    """The gains file's keys (``leadthrough/gains.py`` ``Gains`` and the cores' config models)."""
    return model_reference(Gains, "the gains file")


def robot_reference() -> str:
    """The robot file's keys (``services/common/robot.py`` ``RobotConfig``)."""
    return model_reference(RobotConfig, "the robot file")


# ------------------------------------------------------------------ the message graph


def message_graph() -> str:
    """The declared topics (``contracts/graph.py`` ``TOPICS``) as a Markdown table."""
    rates = {"servo": "servo (`rates.plant`)", "chain": "chain (`rates.chain`)", "event": "sporadic", "stats": "~1 Hz"}
    rows = ["| topic (below `leadthrough/<robot>/`) | message | from | to | rate | recorded | what |"]
    rows.append("| --- | --- | --- | --- | --- | --- | --- |")
    for t in TOPICS:
        pubs = "every service" if set(t.publishers) == set(SERVICES) else ", ".join(t.publishers)
        subs, rec = ", ".join(t.subscribers), "yes" if t.recorded else "no"
        rows.append(f"| `{t.key}` | {t.message} | {pubs} | {subs} | {rates[t.rate]} | {rec} | {_cell(t.doc)} |")
    return "\n".join(rows)


# ------------------------------------------------------------------ the demo's and the study's figures

#: The README's headline rows: the run, what must hold, and the acceptance checks (by the prefix
#: of their names in the demo's summary) that decide its result.
HEADLINE: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    (
        "singularity, supervised",
        "4 Cartesian damping events, κ never below the lower band",
        ("singularity supervised",),
    ),
    ("singularity, baseline", "without the supervisors κ falls below the band", ("singularity baseline",)),
    ("joint limits, supervised", "one joint damping event per joint, no end-stop contact", ("joint_limit supervised",)),
    ("joint limits, baseline", "the arm runs into an end stop", ("joint_limit baseline",)),
    ("stubborn operator", "every joint inside its range, κ ≥ κ_min, no end-stop contact", ("stubborn_operator",)),
    (
        "realtime (1 kHz wall clock)",
        "the singularity and joint-limit results hold",
        ("singularity realtime", "joint_limit realtime", "realtime "),
    ),
    ("position tracking", "rms tracking error ≤ 0.25° per joint", ("position_tracking",)),
    ("teach → replay", "the taught path replayed within 1 mm rms", ("replay",)),
    (
        "operator study (in process)",
        "the predictive supervisor keeps ≥ 95 % of reactive pushes inside; with the hard layer on "
        "no end stop and κ never below κ_min",
        ("study",),
    ),
)


def _f(x: float, digits: int = 3) -> str:
    """``x`` with ``digits`` significant digits (``0.0516``, ``103``)."""
    return f"{x:.{digits}g}"


def _deg(xs: Sequence[float], digits: int = 4) -> str:
    return ", ".join(f"{_f(x, digits)}°" for x in xs)


def _verdict(acceptance: dict[str, bool], prefixes: Sequence[str]) -> str:
    """``pass`` if every check named by one of ``prefixes`` passed, ``FAIL`` if one failed."""
    hits = [ok for name, ok in acceptance.items() if name.startswith(tuple(prefixes))]
    if not hits:
        return "—"
    return "pass" if all(hits) else "**FAIL**"


def _headline_figures(s: dict[str, Any]) -> list[str]:
    """The figure behind each headline row, in :data:`HEADLINE`'s order."""
    sing, jl, st, rt = s["singularity"], s["joint_limit"], s["stubborn_operator"], s["realtime"]
    study = s["study"]["strategies"]
    pred, base = study["predictive"]["by_behaviour"]["reactive"], study["baseline"]["by_behaviour"]["reactive"]
    return [
        f"{sing['supervised']['cartesian_damping_events']} events, min κ {_f(sing['supervised']['min_kappa'])}",
        f"min κ {_f(sing['baseline']['min_kappa'])}",
        f"events {jl['supervised']['joint_damping_events']}, "
        f"max \\|θ\\| {_deg(jl['supervised']['max_abs_joint_deg'])}, "
        f"{jl['supervised']['end_stop_contacts']} contacts",
        f"{jl['baseline']['end_stop_contacts']} end-stop contacts",
        f"{st['end_stop_contacts']} contacts, closest to a range end {_deg(st['to_range_end_deg'], 3)}, "
        f"min κ {_f(st['min_kappa'])}",
        f"min κ {_f(rt['singularity']['min_kappa'])}, joint events {rt['joint_limit']['joint_damping_events']}, "
        f"{rt['joint_limit']['end_stop_contacts']} contacts",
        f"rms {_deg(s['position_tracking']['rms_error_deg'], 2)}",
        f"rms {_f(s['replay']['path_rms_error_mm'], 2)} mm",
        f"{s['study']['operators']} operators: predictive {pred['runs'] - pred['crossings']} of {pred['runs']} "
        f"reactive pushes inside, baseline {base['crossings']} of {base['runs']} cross",
    ]


def headline(s: dict[str, Any]) -> str:
    """The README's table: each run, what must hold, pass/fail and the figure (demo summary)."""
    rows = ["| run | what must hold | result | measured |", "| --- | --- | :---: | --- |"]
    for (run, rule, prefixes), figure in zip(HEADLINE, _headline_figures(s), strict=True):
        rows.append(f"| {run} | {rule} | {_verdict(s['acceptance'], prefixes)} | {figure} |")
    return "\n".join(rows)


def _lag(r: dict[str, Any]) -> str:
    p50, p99 = r["chain_lag_ms"]
    return f"{_f(p50)} / {_f(p99)} ms, {100 * r['stale_setpoint_fraction']:.2f} %"


def demo_figures(s: dict[str, Any]) -> str:
    """The demo's figures of merit (results.md): supervised, baseline and realtime side by side."""
    sing, jl, st, rt = s["singularity"], s["joint_limit"], s["stubborn_operator"], s["realtime"]
    pt, rp = s["position_tracking"], s["replay"]

    def sing_cell(r: dict[str, Any]) -> str:
        return f"{r['cartesian_damping_events']}, {_f(r['min_kappa'])}"

    def jl_cell(r: dict[str, Any]) -> str:
        return f"{r['joint_damping_events']}, [{_deg(r['max_abs_joint_deg'])}], {r['end_stop_contacts']}"

    rows = [
        "| | supervised | baseline | supervised, realtime |",
        "| --- | --- | --- | --- |",
        "| singularity: Cartesian damping events, min κ (lower band 0.04) | "
        f"{sing_cell(sing['supervised'])} | {sing_cell(sing['baseline'])} | {sing_cell(rt['singularity'])} |",
        "| joint limits: joint damping events, max \\|θ\\|, end-stop contacts | "
        f"{jl_cell(jl['supervised'])} | {jl_cell(jl['baseline'])} | {jl_cell(rt['joint_limit'])} |",
        f"| stubborn operator: end-stop contacts, closest to a range end, min κ (κ_min {_f(st['kappa_min'])}), "
        f"safety stops | {st['end_stop_contacts']}, {_deg(st['to_range_end_deg'], 3)}, {_f(st['min_kappa'])}, "
        f"{st['safety_stops']} | | |",
        "| hand chain: lag p50/p99 of the reference's measurement, stale setpoints | "
        f"{_lag(sing['supervised'])} | {_lag(sing['baseline'])} | {_lag(rt['singularity'])} |",
        f"| position tracking, rms error per joint (max) | {_deg(pt['rms_error_deg'], 2)} "
        f"({_deg(pt['max_error_deg'], 2)}) | | |",
        f"| replay of a taught {_f(rp['taught_length_m'], 2)} m path, rms (max) path error | "
        f"{_f(rp['path_rms_error_mm'], 2)} mm ({_f(rp['path_max_error_mm'], 2)} mm) | | |",
    ]
    return "\n".join(rows) + f"\n\nOne demo, {_f(s['wall_s'])} s of wall time on {s['machine']}."


def demo_checks(s: dict[str, Any]) -> str:
    """Every acceptance check of the demo with its result."""
    rows = ["| check | result |", "| --- | :---: |"]
    rows += [f"| {_cell(name)} | {'pass' if ok else '**FAIL**'} |" for name, ok in s["acceptance"].items()]
    return "\n".join(rows)


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def _ci(ci: Sequence[float]) -> str:
    return f"{100 * ci[0]:.1f}–{100 * ci[1]:.1f}"


def study_table(r: dict[str, Any]) -> str:
    """The study's results per strategy (``leadthrough study``'s results.json)."""
    rows = [
        "| strategy | crossing rate, all (ci95, Wilson) | reactive operators: crossing (ci95) | reactive: end stops "
        "| stubborn: crossing, end stops | peak hand force median / p95 | free-space force (change) |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, st in r["strategies"].items():
        re_, stb = st["by_behaviour"]["reactive"], st["by_behaviour"]["stubborn"]
        pf = st["peak_force_n"]
        rows.append(
            f"| `{name}` | {_pct(st['crossing_rate'])} ({_ci(st['ci95'])}) | {re_['crossings']} of {re_['runs']}: "
            f"{_pct(re_['crossing_rate'])} ({_ci(re_['ci95'])}) | {re_['end_stops']} | "
            f"{_pct(stb['crossing_rate'])}, {stb['end_stops']} | {pf['median']:.0f} / {pf['p95']:.0f} N | "
            f"{st['free_space_force_n']:.2f} N ({100 * st['free_space_change']:+.1f} %) |"
        )
    head = (
        f"{r['operators']} operators (seed {r['seed']}, {r['runs']} runs; {r['engine']}, {r['workers']} workers), "
        f"{_f(r['wall_s'])} s of wall time."
    )
    return head + "\n\n" + "\n".join(rows)


def study_by_speed(r: dict[str, Any]) -> str:
    """Reactive operators' crossing rate per approach speed band and strategy."""
    names = list(r["strategies"])
    key = "by_speed_reactive" if "by_speed_reactive" in r["strategies"][names[0]] else "by_speed"
    bands = [b["speed"] for b in r["strategies"][names[0]][key]]
    rows = ["| approach speed | " + " | ".join(f"`{n}`" for n in names) + " |", "| --- |" + " --- |" * len(names)]
    for i, (lo, hi) in enumerate(bands):
        cells = [_pct(r["strategies"][n][key][i]["crossing_rate"]) for n in names]
        rows.append(f"| {lo:g}–{hi:g} m/s | " + " | ".join(cells) + " |")
    who = "reactive operators" if key == "by_speed_reactive" else "all operators"
    return f"Crossing rate of the {who} per approach speed:\n\n" + "\n".join(rows)


def study_headline(r: dict[str, Any]) -> str:
    """The README's study table: per strategy the reactive and stubborn pushes' crossings, the end
    stops, the singularity pushes' closest approach to full reach (the margin a strategy keeps),
    the near-boundary nuisance and, for the held-out
    strategies, the reactive crossings on the shifted population."""
    shifted = ((r.get("heldout") or {}).get("sets") or {}).get("heldout-shifted") or {}
    rows = [
        "| strategy | reactive pushes crossing | stubborn crossing | end stops "
        "| singularity pushes: closest to full reach, median | near-boundary extra work (all tasks) "
        "| shifted population: reactive crossing |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, st in r["strategies"].items():
        re_, stb = st["by_behaviour"]["reactive"], st["by_behaviour"]["stubborn"]
        sing = (st.get("by_experiment") or {}).get("singularity") or {}
        reach = ((sing.get("outcomes") or {}).get("reach_mm") or {}).get("median")
        extra = (st.get("nuisance") or {}).get("extra_work_total_fraction")
        sh = shifted.get(name)
        cells = [
            f"`{name}`",
            f"{re_['crossings']} of {re_['runs']} ({_pct(re_['crossing_rate'])})",
            _pct(stb["crossing_rate"]),
            str(st["end_stops"]),
            "–" if reach is None else f"{reach:.1f} mm",
            "–" if extra is None else _pct(extra),
            "–" if sh is None else f"{sh['reactive_crossings']} of {sh['reactive_runs']}",
        ]
        rows.append("| " + " | ".join(cells) + " |")
    head = f"{r['operators']} simulated operators (seed {r['seed']}), `leadthrough study --n {r['operators']}`:"
    return head + "\n\n" + "\n".join(rows)


def _study_block(name: str) -> str:
    return study_section(name, _load(STUDY_SUMMARY))


def study_section(name: str, r: dict[str, Any]) -> str:
    """One section of the study's report (:mod:`leadthrough.study.report`, ``NAME_section``) from
    the committed summary, its heading one level down (the blocks sit under a section of their own)."""
    from leadthrough.study import report

    lines: list[str] = getattr(report, f"{name}_section")(r)
    return "\n".join(("#" + ln) if ln.startswith("## ") else ln for ln in lines).strip()


# ------------------------------------------------------------------ the checks' own output


def command_output(*args: str) -> str:
    """What ``leadthrough ARGS`` prints (run from the repository, timings dropped), in a text fence."""
    code = "import sys; from leadthrough.cli import main; sys.argv[0] = 'leadthrough'; sys.exit(main())"
    run = subprocess.run([sys.executable, "-c", code, *args], cwd=ROOT, capture_output=True, text=True, check=False)
    if run.returncode not in (0, 1):
        raise RuntimeError(f"leadthrough {' '.join(args)} exited {run.returncode}: {run.stderr.strip()}")
    text = re.sub(r" in \d+(\.\d+)? s:", ":", run.stdout.rstrip())
    return f"```text\n$ leadthrough {' '.join(args)}\n{text}\n```"


# ------------------------------------------------------------------ the documents


def generators() -> dict[str, tuple[str, Callable[[], str]]]:
    """Every block name with the source it is derived from and the function that renders it."""
    return {
        "deploy-reference": ("services/common/deploy.py", deploy_reference),
        "gains-reference": ("leadthrough/gains.py and the cores' config models", gains_reference),
        "robot-reference": ("services/common/robot.py", robot_reference),
        "message-graph": ("contracts/graph.py", message_graph),
        "check-stability": (
            "the shipped robot, gains, deploy and requirements files",
            lambda: command_output("check-stability", "--deploy", "deploy/single-host.yaml"),
        ),
        "check-limits": (
            "the shipped robot and gains files",
            lambda: command_output("check-limits", "--deploy", "deploy/single-host.yaml"),
        ),
        "demo-headline": ("docs/data/demo-summary.json", lambda: headline(_load(DEMO_SUMMARY))),
        "demo-figures": ("docs/data/demo-summary.json", lambda: demo_figures(_load(DEMO_SUMMARY))),
        "demo-checks": ("docs/data/demo-summary.json", lambda: demo_checks(_load(DEMO_SUMMARY))),
        "study-results": ("docs/data/study-summary.json", lambda: study_table(_load(STUDY_SUMMARY))),
        "study-by-speed": ("docs/data/study-summary.json", lambda: study_by_speed(_load(STUDY_SUMMARY))),
        "study-headline": ("docs/data/study-summary.json", lambda: study_headline(_load(STUDY_SUMMARY))),
        **{
            f"study-{name}": ("docs/data/study-summary.json", partial(_study_block, name))
            for name in ("claims", "ablation", "paired", "nuisance", "heldout", "sensitivity", "logistic")
        },
    }


def render(text: str, path: Path | str = "document") -> str:
    """``text`` with the body of every generated block rendered afresh.

    Raises ``KeyError`` naming the file and the block for a block no generator writes.
    """
    table = generators()
    cache: dict[str, str] = {}

    def fill(m: re.Match[str]) -> str:
        name = m.group("name")
        if name not in table:
            raise KeyError(f"{path}: <!-- generated:{name} -->: no generator; known: {', '.join(table)}")
        if name not in cache:
            source, make = table[name]
            cache[name] = HEADER.format(source=f" from {source}") + "\n" + make().rstrip("\n") + "\n"
        return f"<!-- generated:{name} -->\n{cache[name]}<!-- /generated:{name} -->"

    return BLOCK.sub(fill, text)


def documents(root: Path = ROOT) -> list[Path]:
    """README.md and every docs/*.md."""
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def stale(root: Path = ROOT) -> list[Path]:
    """The documents whose generated blocks differ from what the generators write now."""
    out = []
    for doc in documents(root):
        text = doc.read_text(encoding="utf-8")
        if render(text, doc) != text:
            out.append(doc)
    return out


def regenerate(root: Path = ROOT) -> list[Path]:
    """Rewrite every stale document; return the ones written."""
    written = []
    for doc in documents(root):
        text = doc.read_text(encoding="utf-8")
        new = render(text, doc)
        if new != text:
            doc.write_text(new, encoding="utf-8")
            written.append(doc)
    return written


#: The figures docs/ shows, taken from a demo's folder (``--from-demo``): run's file -> docs/figures.
DEMO_FIGURES = {
    "singularity/workspace.png": "singularity-workspace.png",
    "singularity/kappa.png": "singularity-kappa.png",
    "singularity-baseline/kappa.png": "singularity-baseline-kappa.png",
    "joint_limit/joints.png": "joint-limit-joints.png",
    "joint_limit-baseline/workspace.png": "joint-limit-baseline-workspace.png",
    "position_tracking/tracking.png": "position-tracking.png",
    "replay/path.png": "replay-path.png",
}
#: The same from a study's folder (``--from-study``).
STUDY_FIGURES = {
    name: f"study-{name}" for name in ("crossing-rate.png", "peak-force.png", "outcomes.png", "sensitivity.png")
}


def take_figures(src: Path, names: dict[str, str]) -> None:
    """Copy each figure ``src/<run file>`` that exists to ``docs/figures/<name>``."""
    for run_file, name in names.items():
        if (src / run_file).is_file():
            shutil.copyfile(src / run_file, ROOT / "docs" / "figures" / name)


def take_summary(src: Path, dst: Path) -> None:
    """Copy a run's summary ``src`` to ``dst`` as sorted, indented JSON (stable diffs)."""
    if not src.is_file():
        raise SystemExit(f"error: {src}: no such file (run `leadthrough demo` or `leadthrough study` first)")
    dst.parent.mkdir(parents=True, exist_ok=True)
    data = json.loads(src.read_text(encoding="utf-8"))
    dst.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n", encoding="utf-8")


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: regenerate (default), ``--check``, ``--from-demo DIR``, ``--from-study DIR``."""
    ap = argparse.ArgumentParser(prog="python -m leadthrough.docs", description=__doc__.split("\n")[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if a generated block is stale; write nothing")
    ap.add_argument("--from-demo", type=Path, metavar="DIR", help="take DIR/summary.json (leadthrough demo)")
    ap.add_argument("--from-study", type=Path, metavar="DIR", help="take DIR/results.json (leadthrough study)")
    args = ap.parse_args(argv)
    if args.check:
        bad = stale()
        for doc in bad:
            print(f"{doc.relative_to(ROOT)}: generated blocks are stale: run `make docs`", file=sys.stderr)
        return 1 if bad else 0
    if args.from_demo:
        take_summary(args.from_demo / "summary.json", DEMO_SUMMARY)
        take_figures(args.from_demo, DEMO_FIGURES)
    if args.from_study:
        take_summary(args.from_study / "results.json", STUDY_SUMMARY)
        take_figures(args.from_study, STUDY_FIGURES)
    for doc in regenerate():
        print(f"wrote {doc.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
