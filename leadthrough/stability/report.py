"""Render a :class:`~leadthrough.stability.check.Report` as a text table or JSON."""

from __future__ import annotations

import json
import math
from typing import Any

from leadthrough.stability.check import Report, Row

#: How a value of each unit reads: (scale to the shown unit, format, suffix); other units: plain.
_UNITS: dict[str, tuple[float, str, str]] = {
    "s": (1e3, ".2f", " ms"),
    "m": (1e3, ".2f", " mm"),
    "m/s": (1.0, ".3f", " m/s"),
    "%": (100.0, ".0f", " %"),
    "runs": (1.0, ".0f", " runs"),
    "dB": (1.0, ".1f", " dB"),
    "deg": (1.0, ".1f", "°"),
}


def _fmt(value: float, unit: str) -> str:
    """``value`` in SI ``unit`` as the table shows it (s as ms, m as mm, a fraction as %)."""
    if math.isinf(value):
        return "inf"
    if math.isnan(value):
        return "nan"
    scale, spec, suffix = _UNITS.get(unit, (1.0, ".3f", ""))
    return format(value * scale, spec) + suffix


def _required(row: Row) -> str:
    if row.info:
        return "—"
    if row.metric.startswith("closed-loop"):
        return "< 1"
    return f"{row.bound} " + _fmt(row.required, row.unit)


def _verdict(row: Row) -> str:
    if row.info:
        return "info"
    if row.passed:
        return "pass"
    return "warn" if row.advisory else "FAIL"


def _value(row: Row) -> str:
    if row.metric.startswith("closed-loop"):
        return f"{row.value:.5f}"
    return _fmt(row.value, row.unit)


def table(report: Report) -> str:
    """The human-readable table: loop, metric, worst case, margin, required, pass."""
    head = ("loop", "metric", "worst case", "margin", "required", "pass")
    lines = [(r.loop, r.metric, r.worst_case, _value(r), _required(r), _verdict(r)) for r in report.rows]
    widths = [max(len(str(x[i])) for x in [head, *lines]) for i in range(len(head))]
    out = ["  ".join(str(c).ljust(w) for c, w in zip(row, widths, strict=True)).rstrip() for row in [head, *lines]]
    out.insert(1, "  ".join("-" * w for w in widths))
    n_loops = len(report.cases)
    verdict = (
        "all loops pass"
        if report.passed
        else "FAIL: "
        + "; ".join(f"{r.loop} {r.metric} ({r.worst_case})" for r in report.rows if not (r.passed or r.advisory))
    )
    warned = [f"{r.loop} {r.metric} ({r.worst_case})" for r in report.rows if r.advisory and not r.passed]
    if warned:
        verdict += "; advisory, beyond the bound: " + "; ".join(warned)
    runs = f" and {len(report.hold_runs)} hold/resume runs" if report.hold_runs else ""
    out.append("")
    out.append(f"{n_loops} loops analysed{runs} in {report.elapsed:.1f} s: {verdict}")
    return "\n".join(out)


def _num(x: float) -> float | str:
    return x if math.isfinite(x) else ("inf" if x > 0 else ("-inf" if x < 0 else "nan"))


def as_dict(report: Report) -> dict[str, Any]:
    """A JSON-ready dict: pass flag, inputs, rows (SI units: s, dB, deg) and run time [s]."""
    return {
        "passed": report.passed,
        "inputs": report.inputs,
        "elapsed_s": report.elapsed,
        "loops_analysed": len(report.cases),
        "hold_resume_runs": len(report.hold_runs),
        "rows": [
            {
                "loop": r.loop,
                "metric": r.metric,
                "value": _num(r.value),
                "required": _num(r.required),
                "unit": r.unit,
                "passed": r.passed,
                "bound": r.bound,
                "advisory": r.advisory,
                "info": r.info,
                "worst_case": r.worst_case,
                "case": {k: _num(v) for k, v in r.case.items()},
            }
            for r in report.rows
        ],
    }


def as_json(report: Report) -> str:
    """:func:`as_dict` serialised (non-finite numbers as strings, so the output is strict JSON)."""
    return json.dumps(as_dict(report), indent=2, ensure_ascii=False)
