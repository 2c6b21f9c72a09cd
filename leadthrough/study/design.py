"""The task sets (groups) of one ``leadthrough study --n N --seed S``.

* ``main``: N push operators of the main population (seed S) under every strategy;
* ``approach``: near-boundary tasks of the main population (seed S) under every strategy: the
  operator aims at a target inside the usable workspace and stops there (the nuisance probe);
* ``heldout-seed``: push operators of the main population drawn with seed S + 1, under the
  headline strategies (the tuning used neither seed's draws);
* ``heldout-shifted``: push operators of the shifted population (faster hands, slower
  reactions, harder pushes; seed S), under the headline strategies;
* ``sensitivity:<param>:<factor>``: reactive push operators of the main population with one
  parameter of the operator model scaled by ``factor`` (seed S), under baseline and predictive.
  Only reactive operators are drawn: the first K indices whose draw is reactive, so the choice
  is a function of (seed, population) alone.

How many operators each group has is a function of N, :data:`GROUP_SIZES`. One job is one
operator of one group under every strategy of that group; the operator is drawn inside the job
from (seed, index, population, task), so where the job runs does not change what it computes,
and the strategies of a group are paired by construction (the same draws).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from leadthrough.study.sampling import (
    MAIN,
    SENSITIVITY_FACTORS,
    SENSITIVITY_PARAMS,
    SHIFTED,
    OperatorSample,
    Population,
    draw,
    draw_task,
    sensitivity_population,
)
from leadthrough.study.strategies import HEADLINE, STRATEGIES, Strategy

Task = Literal["push", "approach"]
#: The strategies the sensitivity groups compare.
SENSITIVITY_STRATEGIES: tuple[Strategy, ...] = ("baseline", "predictive")


def all_of(n: int) -> int:
    """N: the main group."""
    return n


def quarter(n: int) -> int:
    """N // 4, at least 1: the near-boundary tasks (short runs)."""
    return max(1, n // 4)


def eighth(n: int) -> int:
    """N // 8, at least 1: each held-out set."""
    return max(1, n // 8)


def fortieth(n: int) -> int:
    """N // 40, at least 1: each sensitivity variant."""
    return max(1, n // 40)


#: Operators per group as a function of the study's N, by kind of group (a kind's every group
#: has the same size: both held-out sets, every sensitivity variant). With N = 2000 the study is
#: 2000 x 7 + 500 x 7 + 2 x 250 x 4 + 8 x 50 x 2 = 20 300 runs.
GROUP_SIZES: dict[str, Callable[[int], int]] = {
    "main": all_of,
    "approach": quarter,
    "heldout": eighth,
    "sensitivity": fortieth,
}


def draw_operator(seed: int, index: int, population: Population = MAIN, task: Task = "push") -> OperatorSample:
    """Operator ``index`` of ``population`` for a ``task`` (a push or a near-boundary task), drawn with ``seed``."""
    if task == "approach":
        return draw_task(seed, index, population)
    return draw(seed, index, population)


@dataclass(frozen=True)
class Group:
    """One task set: its operators' population and task, the seed offset from the study's seed,
    the strategies it runs, its size as a function of N, and whether it keeps reactive operators only."""

    name: str
    population: Population
    task: Task
    seed_offset: int
    strategies: tuple[Strategy, ...]
    size: Callable[[int], int]
    reactive_only: bool = False

    def seed(self, study_seed: int) -> int:
        """The seed this group's operators are drawn with."""
        return study_seed + self.seed_offset

    def draw(self, study_seed: int, index: int) -> OperatorSample:
        """The group's operator ``index`` in the study seeded ``study_seed``."""
        return draw_operator(self.seed(study_seed), index, self.population, self.task)

    def indices(self, n: int, study_seed: int, start: int = 0) -> tuple[int, ...]:
        """The operator indices of this group in a study of ``n``: ``start`` on, the reactive ones
        only for a ``reactive_only`` group (the first ones, in index order)."""
        k = self.size(n)
        if not self.reactive_only:
            return tuple(range(start, start + k))
        out: list[int] = []
        i = start
        while len(out) < k:
            if self.draw(study_seed, i).behaviour == "reactive":
                out.append(i)
            i += 1
        return tuple(out)


@dataclass(frozen=True)
class TaskSet:
    """A group resolved for one study: the seed its operators are drawn with and their indices."""

    group: Group
    seed: int
    indices: tuple[int, ...]

    def describe(self) -> dict[str, Any]:
        """A JSON-ready description (for ``results.json`` ``design``)."""
        g = self.group
        d: dict[str, Any] = {
            "name": g.name,
            "population": g.population.name,
            "task": g.task,
            "seed": self.seed,
            "operators": len(self.indices),
            "strategies": list(g.strategies),
            "reactive_only": g.reactive_only,
        }
        if g.reactive_only:
            d["indices"] = list(self.indices)
        elif self.indices:
            d["first_index"] = self.indices[0]
        return d


def _keep(wanted: Sequence[Strategy], of: Sequence[Strategy]) -> tuple[Strategy, ...]:
    return tuple(s for s in wanted if s in of)


def group_list(strategies: Sequence[Strategy] = STRATEGIES, extra: bool = True) -> list[Group]:
    """The groups of a study under ``strategies`` (each group keeps those of its own it is asked
    for; a group left with none is dropped); ``extra`` False: the main group only."""
    strategies = tuple(dict.fromkeys(strategies))
    out = [Group("main", MAIN, "push", 0, strategies, GROUP_SIZES["main"])]
    if not extra:
        return out
    out.append(Group("approach", MAIN, "approach", 0, strategies, GROUP_SIZES["approach"]))
    headline = _keep(strategies, HEADLINE)
    out.append(Group("heldout-seed", MAIN, "push", 1, headline, GROUP_SIZES["heldout"]))
    out.append(Group("heldout-shifted", SHIFTED, "push", 0, headline, GROUP_SIZES["heldout"]))
    sens = _keep(strategies, SENSITIVITY_STRATEGIES)
    for p in SENSITIVITY_PARAMS:
        for f in SENSITIVITY_FACTORS:
            pop = sensitivity_population(p, f)
            out.append(Group(f"sensitivity:{p}:{f}", pop, "push", 0, sens, GROUP_SIZES["sensitivity"], True))
    return [g for g in out if g.strategies]


def groups(
    n: int, seed: int = 0, strategies: Sequence[Strategy] = STRATEGIES, extra: bool = True, start: int = 0
) -> list[TaskSet]:
    """The task sets of ``leadthrough study --n n --seed seed`` (operator indices from ``start``)."""
    if n < 1 or seed < 0 or start < 0:
        raise ValueError(f"need n >= 1, seed >= 0 and start >= 0, got {n}, {seed}, {start}")
    return [TaskSet(g, g.seed(seed), g.indices(n, seed, start)) for g in group_list(strategies, extra)]


def design(sets: Sequence[TaskSet], n: int, seed: int) -> dict[str, Any]:
    """The study's design for ``results.json``: N, the seed, every group with its size and seed."""
    return {
        "n": n,
        "seed": seed,
        "groups": [ts.describe() for ts in sets],
        "sizes": {ts.group.name: len(ts.indices) for ts in sets},
        "seeds": sorted({ts.seed for ts in sets}),
        "runs": sum(len(ts.indices) * len(ts.group.strategies) for ts in sets),
    }
