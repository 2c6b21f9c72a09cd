"""``leadthrough study``: the Monte Carlo over simulated operators, on one process, a pool or Dask.

One task is one operator under every strategy asked for (the operator is drawn inside the
task from ``(seed, index)``, so where a task runs does not change what it computes); the
free-space cost is one task per strategy. Outcomes are put back in (index, strategy) order
before anything is written, so ``--workers`` and ``--cluster`` give byte-identical
``runs.jsonl`` and ``results.json`` (apart from the timing fields) for the same seed.

Writes ``DIR/runs.jsonl`` (one outcome per line, with its operator), ``DIR/results.json``
(:mod:`leadthrough.study.results`), ``DIR/crossing-rate.png``, ``DIR/peak-force.png`` and
``DIR/index.md`` (the table and the figures).
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from leadthrough.study import figures, results
from leadthrough.study.sampling import draw
from leadthrough.study.simulate import RunOutcome, free_space_force, run_one
from leadthrough.study.strategies import STRATEGIES, Strategy

T = TypeVar("T")
Progress = Callable[[int, int], None]  # (tasks done, tasks in all)


def run_operator(seed: int, index: int, strategies: Sequence[Strategy]) -> list[dict[str, Any]]:
    """Operator ``index`` of the study seeded ``seed`` under each strategy: outcome dicts."""
    s = draw(seed, index)
    return [run_one(s, st).to_dict() for st in strategies]


def _free_space(strategy: Strategy) -> tuple[str, float]:
    return strategy, free_space_force(strategy)


def _task(job: tuple[str, Any]) -> Any:
    kind, args = job
    if kind == "operator":
        return run_operator(*args)
    return _free_space(args)


@dataclass
class StudyResult:
    """Outcomes in (index, strategy) order, the free-space cost per strategy [N], the results document."""

    outcomes: list[RunOutcome]
    free_space: dict[str, float]
    results: dict[str, Any]
    wall: float


def _outcome(d: dict[str, Any]) -> RunOutcome:
    d = dict(d)
    d["max_abs_deg"] = tuple(d["max_abs_deg"])
    if "to_end_deg" in d:
        d["to_end_deg"] = tuple(d["to_end_deg"])
    return RunOutcome(**d)


def _map_serial(jobs: list[tuple[str, Any]], progress: Progress | None) -> list[Any]:
    out = []
    for i, j in enumerate(jobs):
        out.append(_task(j))
        if progress:
            progress(i + 1, len(jobs))
    return out


def _map_pool(jobs: list[tuple[str, Any]], workers: int, progress: Progress | None) -> list[Any]:
    out: list[Any] = []
    with ProcessPoolExecutor(max_workers=workers) as ex:
        for i, r in enumerate(ex.map(_task, jobs, chunksize=max(1, len(jobs) // (workers * 16)))):
            out.append(r)
            if progress:
                progress(i + 1, len(jobs))
    return out


def _map_dask(jobs: list[tuple[str, Any]], address: Any, progress: Progress | None) -> list[Any]:
    try:
        from distributed import Client, as_completed
    except ImportError as exc:  # the optional extra
        raise RuntimeError("--cluster needs Dask: pip install 'leadthrough[cluster]'") from exc
    with Client(address) as client:
        futures = client.map(_task, jobs, pure=False)
        for done, _ in enumerate(as_completed(futures), 1):
            if progress:
                progress(done, len(jobs))
        return list(client.gather(futures))


def run_study(
    n: int,
    seed: int = 0,
    strategies: Sequence[Strategy] = STRATEGIES,
    workers: int = 1,
    cluster: Any = None,
    progress: Progress | None = None,
    start: int = 0,
) -> StudyResult:
    """Operators ``start .. start + n - 1`` under ``strategies``: serially (``workers`` 1), on a
    process pool of ``workers``, or on the Dask scheduler at ``cluster`` (an address or a
    ``distributed`` cluster object)."""
    if n < 1 or workers < 1:
        raise ValueError(f"need n >= 1 and workers >= 1, got {n}, {workers}")
    bad = [s for s in strategies if s not in STRATEGIES]
    if bad or not strategies:
        raise ValueError(f"unknown strategies {bad}; strategies are {', '.join(STRATEGIES)}")
    strategies = list(dict.fromkeys(strategies))
    jobs: list[tuple[str, Any]] = [("free", s) for s in strategies]
    jobs += [("operator", (seed, i, tuple(strategies))) for i in range(start, start + n)]
    t0 = time.monotonic()
    if cluster is not None:
        raw = _map_dask(jobs, cluster, progress)
    elif workers > 1:
        raw = _map_pool(jobs, workers, progress)
    else:
        raw = _map_serial(jobs, progress)
    wall = time.monotonic() - t0
    free_space = dict(raw[: len(strategies)])
    outcomes = [_outcome(d) for batch in raw[len(strategies) :] for d in batch]
    meta = {
        "seed": seed,
        "operators": n,
        "first_index": start,
        "runs": len(outcomes),
        "wall_s": round(wall, 1),
        "engine": "dask" if cluster is not None else ("pool" if workers > 1 else "serial"),
        "workers": workers,
    }
    doc = results.summarise(outcomes, free_space, meta)
    return StudyResult(outcomes, free_space, doc, wall)


def write_study(res: StudyResult, out: Path | str, seed: int) -> list[Path]:
    """Write runs.jsonl, results.json and the two figures into ``out``; return their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = out / "runs.jsonl"
    with runs.open("w") as f:
        for o in res.outcomes:
            f.write(json.dumps({**o.to_dict(), "operator": draw(seed, o.index).to_dict()}) + "\n")
    rj = out / "results.json"
    rj.write_text(json.dumps(res.results, indent=2) + "\n")
    paths = [
        runs,
        rj,
        figures.crossing_figure(res.results, out / "crossing-rate.png"),
        figures.peak_force_figure(res.outcomes, out / "peak-force.png"),
    ]
    doc = res.results
    index = out / "index.md"
    index.write_text(
        "\n".join(
            [
                f"# Operator study: {doc['operators']} simulated operators, seed {doc['seed']}",
                "",
                f"{doc['runs']} runs in {doc['wall_s']} s ({doc['engine']}, {doc['workers']} worker(s)); every run is "
                "the real cores, the operator core and the ScaraPlant FMU in one process.",
                "",
                "```text",
                table(doc),
                "```",
                "",
                "![](crossing-rate.png)",
                "",
                "![](peak-force.png)",
                "",
            ]
        )
    )
    return [*paths, index]


def _bar(done: int, total: int) -> None:
    if sys.stderr.isatty() or done == total or done % max(1, total // 20) == 0:
        print(f"\rstudy: {done}/{total} tasks", end="\n" if done == total else "", file=sys.stderr, flush=True)


def table(doc: dict[str, Any]) -> str:
    """A text table of the results document."""
    lines = [
        "crossing: kappa below the lower band or a joint past its zone end; reactive: the reactive operators' rate",
        f"{'strategy':<11} {'runs':>5} {'crossing':>9} {'ci95':>17} {'reactive':>9} {'end stop':>9} "
        f"{'peak F p95':>10} {'free space':>10}",
    ]
    for name, d in doc["strategies"].items():
        ci = d["ci95"]
        rr = d["by_behaviour"]["reactive"]["crossing_rate"]
        fs = d.get("free_space_force_n")
        lines.append(
            f"{name:<11} {d['runs']:>5} {d['crossing_rate']:>9.3f} {f'[{ci[0]:.3f}, {ci[1]:.3f}]':>17} "
            f"{'-' if rr is None else f'{rr:.3f}':>9} {d['end_stop_rate']:>9.3f} "
            f"{d['peak_force_n']['p95']:>8.1f} N {'-' if fs is None else f'{fs:.2f} N':>10}"
        )
    return "\n".join(lines)


def cli(args: Any) -> int:
    """``leadthrough study``."""
    strategies: Iterable[Strategy] = args.strategies or STRATEGIES
    try:
        res = run_study(args.n, args.seed, list(strategies), args.workers, args.cluster, _bar)
    except (ValueError, RuntimeError) as exc:
        print(f"study: {exc}", file=sys.stderr)
        return 2
    code = 0
    if args.verify:
        from leadthrough.study.distributed import verify

        print(f"study: repeating {args.verify} run(s) on the distributed system", file=sys.stderr)
        check = verify(res.outcomes, args.seed, args.verify, Path(args.out) / "distributed")
        res.results["distributed_check"] = check
        if check["agree"] != check["runs"]:
            bad = [f"{c['index']}/{c['strategy']}" for c in check["cases"] if not c["agree"]]
            print(f"study: FAIL: the distributed system disagrees on {', '.join(bad)}", file=sys.stderr)
            code = 1
    paths = write_study(res, args.out, args.seed)
    print(table(res.results))
    if args.verify:
        c = res.results["distributed_check"]
        print(f"distributed system: {c['agree']} of {c['runs']} repeated runs agree")
    cpu = os.cpu_count() or 1
    print(
        f"{len(res.outcomes)} runs of {args.n} operators in {res.wall:.1f} s ({res.results['engine']}, "
        f"{args.workers} worker(s) on {cpu} cores); wrote {', '.join(str(p) for p in paths)}",
        file=sys.stderr,
    )
    return code
