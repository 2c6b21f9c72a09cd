"""``leadthrough study``: the Monte Carlo over simulated operators, on one process, a pool or Dask.

The study is a list of task sets (:mod:`leadthrough.study.design`: the main push operators, the
near-boundary tasks, the held-out sets, the sensitivity variants). One job is one operator of
one task set under every strategy of that set (the operator is drawn inside the job from
``(seed, index, population, task)``, so where a job runs does not change what it computes); the
free-space cost is one job per strategy. Jobs are handed out longest first (by the run's plant
time cap, :func:`~leadthrough.study.sampling.duration`), one at a time, so the workers stay busy
although a stubborn push lasts many times a near-boundary task; the outcomes are put back in
(task set, index, strategy) order before anything is written, so ``--workers`` and ``--cluster``
give byte-identical ``runs.jsonl`` and ``results.json`` (apart from the timing fields) for the
same seed.

Writes ``DIR/runs.jsonl`` (one outcome per line, with its group and its operator),
``DIR/results.json`` (:mod:`leadthrough.study.results`), the figures, ``DIR/index.md`` (the
table and the figures) and ``DIR/report.md`` (:mod:`leadthrough.study.report`).
"""

from __future__ import annotations

import itertools
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from leadthrough.study import design, figures, report, results
from leadthrough.study.sampling import MAIN, OperatorSample, Population, duration
from leadthrough.study.simulate import FREE_SPACE_MOVES, FREE_SPACE_WINDOW, RunOutcome, free_space_force, run_one
from leadthrough.study.strategies import STRATEGIES, TUNED_FILE, Strategy

Progress = Callable[[int, int], None]  # (jobs done, jobs in all)
Job = tuple[str, Any]
#: Fields of ``results.json`` that depend on where and how fast the study ran, not on its runs.
TIMING_FIELDS = ("wall_s", "engine", "workers")


def run_operator(
    seed: int,
    index: int,
    strategies: Sequence[Strategy],
    population: Population = MAIN,
    task: design.Task = "push",
) -> list[dict[str, Any]]:
    """Operator ``index`` of ``population`` for ``task``, drawn with ``seed``, under each strategy: outcome dicts."""
    s = design.draw_operator(seed, index, population, task)
    return [run_one(s, st).to_dict() for st in strategies]


def _free_space(strategy: Strategy) -> tuple[str, float]:
    return strategy, free_space_force(strategy)


def _task(job: Job) -> Any:
    kind, args = job
    if kind == "operator":
        return run_operator(*args)
    return _free_space(args)


@dataclass
class StudyResult:
    """Outcomes in (group, index, strategy) order, the free-space cost per strategy [N], the
    results document, the wall time [s], and every run's operator by (group, index)."""

    outcomes: list[RunOutcome]
    free_space: dict[str, float]
    results: dict[str, Any]
    wall: float
    operators: dict[tuple[str, int], OperatorSample] = field(default_factory=dict)


def _outcome(d: dict[str, Any], group: str) -> RunOutcome:
    """The outcome of an outcome dict (JSON lists back to tuples), tagged with its group."""
    d = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
    d["group"] = group
    return RunOutcome(**d)


def _map_serial(jobs: list[Job], order: list[int], progress: Progress | None) -> list[Any]:
    out: list[Any] = [None] * len(jobs)
    for done, i in enumerate(order, 1):
        out[i] = _task(jobs[i])
        if progress:
            progress(done, len(jobs))
    return out


def _map_pool(jobs: list[Job], order: list[int], workers: int, progress: Progress | None) -> list[Any]:
    """The jobs on a process pool, handed out in ``order`` (longest first), at most two per
    worker in flight so a free worker always takes the longest job left."""
    out: list[Any] = [None] * len(jobs)
    todo = list(reversed(order))
    running: dict[Future[Any], int] = {}
    done = 0
    with ProcessPoolExecutor(max_workers=workers) as ex:
        while todo or running:
            while todo and len(running) < 2 * workers:
                i = todo.pop()
                running[ex.submit(_task, jobs[i])] = i
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in finished:
                out[running.pop(fut)] = fut.result()
                done += 1
                if progress:
                    progress(done, len(jobs))
    return out


def _map_dask(jobs: list[Job], order: list[int], address: Any, progress: Progress | None) -> list[Any]:
    try:
        from distributed import Client, as_completed
    except ImportError as exc:  # the optional extra
        raise RuntimeError("--cluster needs Dask: pip install 'leadthrough[cluster]'") from exc
    with Client(address) as client:
        # priority: the scheduler starts the longest jobs first
        futures = [
            client.submit(_task, jobs[i], pure=False, priority=len(order) - rank) for rank, i in enumerate(order)
        ]
        for done, _ in enumerate(as_completed(futures), 1):
            if progress:
                progress(done, len(jobs))
        gathered = client.gather(futures)
    out: list[Any] = [None] * len(jobs)
    for i, r in zip(order, gathered, strict=True):
        out[i] = r
    return out


def _check(n: int, workers: int, strategies: Sequence[Strategy]) -> list[Strategy]:
    if n < 1 or workers < 1:
        raise ValueError(f"need n >= 1 and workers >= 1, got {n}, {workers}")
    bad = [s for s in strategies if s not in STRATEGIES]
    if bad or not strategies:
        raise ValueError(f"unknown strategies {bad}; strategies are {', '.join(STRATEGIES)}")
    return list(dict.fromkeys(strategies))


def _jobs(
    sets: Sequence[design.TaskSet], strategies: Sequence[Strategy]
) -> tuple[list[Job], list[float], dict[tuple[str, int], OperatorSample]]:
    """The jobs (free space first, then every task set's operators), each job's expected cost
    [s of plant time], and the operators the jobs will draw (by group and index)."""
    free_cost = FREE_SPACE_WINDOW[1] * len(FREE_SPACE_MOVES)
    jobs: list[Job] = [("free", s) for s in strategies]
    cost = [free_cost] * len(jobs)
    operators: dict[tuple[str, int], OperatorSample] = {}
    for ts in sets:
        g = ts.group
        for i in ts.indices:
            s = design.draw_operator(ts.seed, i, g.population, g.task)
            operators[(g.name, i)] = s
            jobs.append(("operator", (ts.seed, i, g.strategies, g.population, g.task)))
            cost.append(duration(s) * len(g.strategies))
    return jobs, cost, operators


def tuned() -> dict[str, Any] | None:
    """The tuned parameters as written (:data:`~leadthrough.study.strategies.TUNED_FILE`), None when there are none."""
    return json.loads(TUNED_FILE.read_text()) if TUNED_FILE.is_file() else None


def run_study(
    n: int,
    seed: int = 0,
    strategies: Sequence[Strategy] = STRATEGIES,
    workers: int = 1,
    cluster: Any = None,
    progress: Progress | None = None,
    start: int = 0,
    extra: bool = True,
) -> StudyResult:
    """The study of ``n`` (operators ``start`` on) under ``strategies``: every task set of
    :func:`leadthrough.study.design.groups` (``extra`` False: the main one only), serially
    (``workers`` 1), on a process pool of ``workers``, or on the Dask scheduler at ``cluster``
    (an address or a ``distributed`` cluster object)."""
    strategies = _check(n, workers, strategies)
    sets = design.groups(n, seed, strategies, extra, start)
    jobs, cost, operators = _jobs(sets, strategies)
    order = sorted(range(len(jobs)), key=lambda i: (-cost[i], i))
    if isinstance(progress, ProgressBar):
        progress.expect([cost[i] for i in order])
    t0 = time.monotonic()
    if cluster is not None:
        raw = _map_dask(jobs, order, cluster, progress)
    elif workers > 1:
        raw = _map_pool(jobs, order, workers, progress)
    else:
        raw = _map_serial(jobs, order, progress)
    wall = time.monotonic() - t0
    free_space = dict(raw[: len(strategies)])
    batches = iter(raw[len(strategies) :])
    outcomes = [_outcome(d, ts.group.name) for ts in sets for _ in ts.indices for d in next(batches)]
    meta = {
        "seed": seed,
        "operators": n,
        "first_index": start,
        "runs": len(outcomes),
        "wall_s": round(wall, 1),
        "engine": "dask" if cluster is not None else ("pool" if workers > 1 else "serial"),
        "workers": workers,
        "design": design.design(sets, n, seed),
    }
    doc = results.summarise(outcomes, free_space, meta, tuning=tuned())
    return StudyResult(outcomes, free_space, doc, wall, operators)


def default_command(doc: dict[str, Any]) -> str:
    """The command line that makes a study with ``doc``'s N, seed, strategies and task sets."""
    groups = doc.get("design", {}).get("groups", [])
    only_main = [g["name"] for g in groups] == ["main"]
    return (
        f"leadthrough study --n {doc['operators']} --seed {doc['seed']} --strategies {' '.join(doc['strategies'])}"
        + (" --no-extra" if only_main else "")
    )


def write_study(res: StudyResult, out: Path | str, seed: int, command: str | None = None) -> list[Path]:
    """Write runs.jsonl, results.json, the figures, index.md and report.md (which names
    ``command``, by default :func:`default_command`) into ``out``; return their paths.
    ``seed`` is the study's (each run's operator is the one its job drew)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = out / "runs.jsonl"
    with runs.open("w") as f:
        for o in res.outcomes:
            s = res.operators[(o.group, o.index)]
            f.write(json.dumps({**o.to_dict(), "group": o.group, "operator": s.to_dict()}) + "\n")
    rj = out / "results.json"
    rj.write_text(json.dumps(res.results, indent=2) + "\n")
    paths = [runs, rj, *figures.write_all(res.results, res.outcomes, out)]
    doc = res.results
    index = out / "index.md"
    index.write_text(
        "\n".join(
            [
                f"# Operator study: {doc['operators']} simulated operators, seed {seed}",
                "",
                f"{doc['runs']} runs in {doc['wall_s']} s ({doc['engine']}, {doc['workers']} worker(s)); every run is "
                "the real cores, the operator core and the ScaraPlant FMU in one process. "
                "The full report, with every task set: [report.md](report.md).",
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
    rep = report.write_report(doc, out, command or default_command(doc))
    return [*paths, index, rep]


def _clock(seconds: float) -> str:
    m, s = divmod(round(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class ProgressBar:
    """A :data:`Progress` callback drawing done/total, the rate [jobs/s] and the time left on
    ``stream``: redrawn in place (``\\r``) on a terminal, a line every 5 % otherwise.

    Without :meth:`expect` the time left assumes every job lasts as long; with it, the elapsed
    time scales by the expected cost left over the expected cost done (the jobs are handed out
    longest first, so counting jobs alone would overstate it)."""

    def __init__(self, stream: IO[str] | None = None, width: int = 30, label: str = "study") -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self.label = label
        self.t0 = time.monotonic()
        self._step = -1  # the last 5 % step written (not a terminal)
        self._drawn = 0.0  # when the bar was last redrawn (terminal)
        self._cum: list[float] = []  # expected cost of the first k jobs handed out, k = 0, 1, ...

    def expect(self, costs: Sequence[float]) -> None:
        """The expected cost of each job (any unit), in the order the jobs are handed out."""
        self._cum = [0.0, *itertools.accumulate(costs)]

    def line(self, done: int, total: int, elapsed: float) -> str:
        """The bar's text after ``done`` of ``total`` jobs in ``elapsed`` [s]."""
        frac = done / total if total else 1.0
        fill = round(self.width * frac)
        rate = done / elapsed if elapsed > 0 else 0.0
        if len(self._cum) == total + 1 and done > 0 and self._cum[done] > 0:
            left = elapsed * (self._cum[total] - self._cum[done]) / self._cum[done]
        else:
            left = (total - done) / rate if rate > 0 else float("nan")
        eta = _clock(left) if left == left else "?"
        return (
            f"{self.label}: [{'#' * fill}{'.' * (self.width - fill)}] {done}/{total} jobs {100 * frac:5.1f} % "
            f"{rate:.2f} jobs/s, {_clock(elapsed)} elapsed, ETA {eta}"
        )

    def __call__(self, done: int, total: int) -> None:
        now = time.monotonic()
        last = done >= total
        if self.stream.isatty():
            if last or now - self._drawn >= 0.2:
                self._drawn = now
                self.stream.write("\r" + self.line(done, total, now - self.t0) + ("\n" if last else ""))
                self.stream.flush()
            return
        step = 20 * done // total if total else 20
        if step > self._step:
            self._step = step
            self.stream.write(self.line(done, total, now - self.t0) + "\n")
            self.stream.flush()


def table(doc: dict[str, Any]) -> str:
    """A text table of the results document (the main task set)."""
    lines = [
        "crossing: kappa below the lower band or a joint past its zone end; reactive: the reactive operators' rate",
        f"{'strategy':<18} {'runs':>5} {'crossing':>9} {'ci95':>17} {'reactive':>9} {'end stop':>9} "
        f"{'peak F p95':>10} {'free space':>10}",
    ]
    for name, d in doc["strategies"].items():
        ci = d["ci95"]
        rr = d["by_behaviour"]["reactive"]["crossing_rate"]
        fs = d.get("free_space_force_n")
        lines.append(
            f"{name:<18} {d['runs']:>5} {d['crossing_rate']:>9.3f} {f'[{ci[0]:.3f}, {ci[1]:.3f}]':>17} "
            f"{'-' if rr is None else f'{rr:.3f}':>9} {d['end_stop_rate']:>9.3f} "
            f"{d['peak_force_n']['p95']:>8.1f} N {'-' if fs is None else f'{fs:.2f} N':>10}"
        )
    return "\n".join(lines)


def command_line(args: Any) -> str:
    """The ``leadthrough study`` command line of parsed ``args`` (what report.md names)."""
    parts = ["leadthrough study", f"--n {args.n}", f"--seed {args.seed}"]
    if args.strategies:
        parts.append("--strategies " + " ".join(args.strategies))
    if getattr(args, "no_extra", False):
        parts.append("--no-extra")
    if args.workers != 1:
        parts.append(f"--workers {args.workers}")
    if args.cluster:
        parts.append(f"--cluster {args.cluster}")
    if args.verify:
        parts.append(f"--verify {args.verify}")
    parts.append(f"--out {args.out}")
    return " ".join(parts)


def _verify(res: StudyResult, args: Any) -> int:
    """Repeat ``args.verify`` main-set runs on the distributed system; 1 when one disagrees."""
    from leadthrough.study.distributed import verify

    print(f"study: repeating {args.verify} run(s) on the distributed system", file=sys.stderr)
    main = [o for o in res.outcomes if o.group == "main"]
    check = verify(main, args.seed, args.verify, Path(args.out) / "distributed")
    res.results["distributed_check"] = check
    if check["agree"] != check["runs"]:
        bad = [f"{c['index']}/{c['strategy']}" for c in check["cases"] if not c["agree"]]
        print(f"study: FAIL: the distributed system disagrees on {', '.join(bad)}", file=sys.stderr)
        return 1
    return 0


def cli(args: Any) -> int:
    """``leadthrough study``."""
    strategies: Sequence[Strategy] = args.strategies or STRATEGIES
    extra = not getattr(args, "no_extra", False)
    try:
        res = run_study(args.n, args.seed, strategies, args.workers, args.cluster, ProgressBar(), extra=extra)
    except (ValueError, RuntimeError) as exc:
        print(f"study: {exc}", file=sys.stderr)
        return 2
    code = _verify(res, args) if args.verify else 0
    paths = write_study(res, args.out, args.seed, command_line(args))
    print(table(res.results))
    if args.verify:
        c = res.results["distributed_check"]
        print(f"distributed system: {c['agree']} of {c['runs']} repeated runs agree")
    cpu = os.cpu_count() or 1
    print(
        f"{len(res.outcomes)} runs ({args.n} operators in the main set) in {res.wall:.1f} s "
        f"({len(res.outcomes) / max(res.wall, 1e-9):.1f} runs/s; {res.results['engine']}, {args.workers} worker(s) "
        f"on {cpu} cores); wrote {', '.join(str(p) for p in paths)}",
        file=sys.stderr,
    )
    print(f"report: {paths[-1]}")
    return code


def without_timing(doc: dict[str, Any]) -> dict[str, Any]:
    """``doc`` without :data:`TIMING_FIELDS` (what two engines must agree on)."""
    return {k: v for k, v in doc.items() if k not in TIMING_FIELDS}
