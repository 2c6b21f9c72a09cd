"""The study's task sets (leadthrough/study/design.py) and its runner: the engines give the same
files, every task set is paired, the report names its command, the progress reaches its end."""

from __future__ import annotations

import io
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest

from leadthrough.cli import main
from leadthrough.study import design
from leadthrough.study.runner import ProgressBar, run_study, without_timing, write_study
from leadthrough.study.sampling import MAIN, SENSITIVITY_FACTORS, SENSITIVITY_PARAMS, SHIFTED, draw
from leadthrough.study.strategies import HEADLINE, STRATEGIES

SENSITIVITY = [f"sensitivity:{p}:{f}" for p in SENSITIVITY_PARAMS for f in SENSITIVITY_FACTORS]


def test_the_task_sets_of_a_study_of_40() -> None:
    sets = design.groups(40, seed=7)
    by = {ts.group.name: ts for ts in sets}
    assert list(by) == ["main", "approach", "heldout-seed", "heldout-shifted", *SENSITIVITY]
    assert {k: len(ts.indices) for k, ts in by.items()} == {
        "main": 40,
        "approach": 10,
        "heldout-seed": 5,
        "heldout-shifted": 5,
        **{k: 1 for k in SENSITIVITY},
    }
    assert by["main"].indices == tuple(range(40)) and by["main"].group.strategies == STRATEGIES
    assert by["approach"].group.task == "approach" and by["approach"].group.strategies == STRATEGIES
    assert by["heldout-seed"].seed == 8 and by["heldout-seed"].group.population == MAIN
    assert by["heldout-shifted"].seed == 7 and by["heldout-shifted"].group.population == SHIFTED
    for name in ("heldout-seed", "heldout-shifted"):
        assert by[name].group.strategies == HEADLINE
    for name in SENSITIVITY:
        ts = by[name]
        assert ts.group.strategies == ("baseline", "predictive") and ts.group.reactive_only
        # the first reactive draws: every index skipped before the last one kept is stubborn
        kept = set(ts.indices)
        for i in range(ts.indices[-1] + 1):
            assert (ts.group.draw(7, i).behaviour == "reactive") == (i in kept), (name, i)
    doc = design.design(sets, 40, 7)
    assert doc["sizes"]["approach"] == 10 and doc["runs"] == 40 * 7 + 10 * 7 + 2 * 5 * 4 + 8 * 2
    assert json.loads(json.dumps(doc)) == doc


def test_the_sizes_grow_with_n_and_the_task_sets_follow_the_strategies() -> None:
    assert {k: f(2000) for k, f in design.GROUP_SIZES.items()} == {
        "main": 2000,
        "approach": 500,
        "heldout": 250,
        "sensitivity": 50,
    }
    assert [ts.group.name for ts in design.groups(40, extra=False)] == ["main"]
    only = {ts.group.name: ts.group.strategies for ts in design.groups(40, strategies=["repulsive", "paper"])}
    assert only == {
        "main": ("repulsive", "paper"),
        "approach": ("repulsive", "paper"),
        "heldout-seed": ("repulsive", "paper"),
        "heldout-shifted": ("repulsive", "paper"),
    }  # no sensitivity set: it compares baseline and predictive
    assert design.groups(40, start=100)[0].indices == tuple(range(100, 140))
    with pytest.raises(ValueError):
        design.groups(0)


def _runs(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in (path / "runs.jsonl").read_text().splitlines()]


def _assert_paired(runs: list[dict[str, Any]], doc: dict[str, Any]) -> None:
    """Every strategy of a group ran on the same indices, with the same operator per index."""
    indices: dict[str, dict[str, list[int]]] = defaultdict(lambda: defaultdict(list))
    operator: dict[tuple[str, int], dict[str, Any]] = {}
    for r in runs:
        indices[r["group"]][r["strategy"]].append(r["index"])
        assert operator.setdefault((r["group"], r["index"]), r["operator"]) == r["operator"], r
        assert r["operator"]["index"] == r["index"]
    groups = {g["name"]: g for g in doc["design"]["groups"]}
    assert set(indices) == set(groups)
    for name, per in indices.items():
        assert list(per) == groups[name]["strategies"], name
        first = next(iter(per.values()))
        assert len(first) == groups[name]["operators"]
        assert all(v == first for v in per.values()), name


def test_a_tiny_study_is_the_same_serially_and_on_a_pool_and_every_task_set_is_paired(tmp_path: Path) -> None:
    calls: list[tuple[int, int]] = []
    a = run_study(16, seed=2, progress=lambda d, n: calls.append((d, n)))
    b = run_study(16, seed=2, workers=2)
    total = calls[-1][1]
    assert calls[-1] == (total, total) and [d for d, _ in calls] == list(range(1, total + 1))
    write_study(a, tmp_path / "a", 2, "leadthrough study --n 16 --seed 2 --out a")
    write_study(b, tmp_path / "b", 2)
    assert (tmp_path / "a" / "runs.jsonl").read_bytes() == (tmp_path / "b" / "runs.jsonl").read_bytes()
    da = json.loads((tmp_path / "a" / "results.json").read_text())
    db = json.loads((tmp_path / "b" / "results.json").read_text())
    assert (da["engine"], db["engine"]) == ("serial", "pool")
    assert without_timing(da) == without_timing(db)
    runs = _runs(tmp_path / "a")
    assert len(runs) == da["runs"] == da["design"]["runs"] == len(a.outcomes)
    # one job per operator of a task set, one per strategy's free-space cost
    assert total == len(STRATEGIES) + sum(g["operators"] for g in da["design"]["groups"])
    _assert_paired(runs, da)
    kinds = {(r["group"], r["operator"]["task"], r["operator"]["population"]) for r in runs}
    assert ("approach", "approach", "main") in kinds and ("heldout-shifted", "push", "shifted") in kinds
    sens = [r for r in runs if r["group"].startswith("sensitivity:")]
    assert sens and all(r["behaviour"] == "reactive" for r in sens)
    held = [r for r in runs if r["group"] == "heldout-seed"]
    assert held and all(r["operator"] == draw(3, r["index"]).to_dict() for r in held)
    report = (tmp_path / "a" / "report.md").read_text()
    assert "leadthrough study --n 16 --seed 2 --out a" in report
    assert "leadthrough study --n 16 --seed 2" in (tmp_path / "b" / "report.md").read_text()
    assert "report.md" in (tmp_path / "a" / "index.md").read_text()


def test_the_pairing_check_refuses_unpaired_runs() -> None:
    res = run_study(2, seed=5, strategies=["baseline", "paper"], extra=False)
    from leadthrough.study import results

    unpaired = [o for o in res.outcomes if not (o.strategy == "paper" and o.index == 1)]
    with pytest.raises(ValueError):
        results.summarise(unpaired, res.free_space)
    results.summarise(res.outcomes, res.free_space)  # the paired runs pass


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_the_progress_bar() -> None:
    log = io.StringIO()
    bar = ProgressBar(log)
    for d in range(1, 201):
        bar(d, 200)
    lines = log.getvalue().splitlines()
    assert len(lines) == 21  # 0 %, then every 5 % up to 100 %
    assert "\r" not in log.getvalue()
    assert lines[-1].startswith("study: [" + "#" * 30 + "] 200/200 jobs 100.0 %") and "ETA 0:00" in lines[-1]
    assert "10/200 jobs" in lines[1] and "jobs/s" in lines[1]
    tty = _Tty()
    bar = ProgressBar(tty)
    for d in range(1, 4):
        bar(d, 3)
    text = tty.getvalue()
    assert text.startswith("\rstudy: [") and "3/3 jobs 100.0 %" in text.split("\r")[-1]
    assert text.endswith("\n") and text.count("\n") == 1
    assert ProgressBar(io.StringIO()).line(0, 10, 0.0).endswith("ETA ?")
    # expected costs: the long job done first leaves a quarter of the work, not half the jobs
    bar = ProgressBar(io.StringIO())
    assert bar.line(1, 2, 30.0).endswith("ETA 0:30")
    bar.expect([3.0, 1.0])
    assert bar.line(1, 2, 30.0).endswith("ETA 0:10") and bar.line(2, 2, 40.0).endswith("ETA 0:00")


def test_cli_main_set_only_names_the_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "s"
    assert main(["study", "--n", "1", "--no-extra", "--strategies", "paper", "--seed", "3", "--out", str(out)]) == 0
    doc = json.loads((out / "results.json").read_text())
    assert [g["name"] for g in doc["design"]["groups"]] == ["main"] and doc["runs"] == 1
    printed = capsys.readouterr()
    assert f"report: {out / 'report.md'}" in printed.out
    assert "2/2 jobs 100.0 %" in printed.err  # the progress bar on stderr
    assert (
        f"leadthrough study --n 1 --seed 3 --strategies paper --no-extra --out {out}" in (out / "report.md").read_text()
    )
    with pytest.raises(SystemExit):
        main(["study", "--n", "1", "--out", str(out), "--strategies", "nonsense"])
