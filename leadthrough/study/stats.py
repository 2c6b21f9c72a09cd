"""The study's statistics: small numerical functions on paired runs, each with its textbook reference.

* :func:`mcnemar`: the exact McNemar test of two strategies run on the same operators, on the
  binary outcome (crossed or not): under the null hypothesis each discordant pair (one strategy
  crossed, the other held) goes either way with probability 1/2, so the smaller discordant count
  is binomial(b + c, 1/2) (McNemar 1947; the exact form: Fay, "Two-sided exact tests and matching
  confidence intervals for discrete data", R Journal 2010).
* :func:`paired_bootstrap_ci`: a percentile bootstrap interval of a statistic (the median by
  default) of the per-operator differences ``a - b`` (Efron and Tibshirani, "An Introduction to the
  Bootstrap", 1993, ch. 13); resampling whole operators keeps the pairing.
* :func:`logistic_fit`: logistic regression of a binary outcome on one covariate by Newton's
  method (iteratively reweighted least squares) with a small ridge penalty, so that a perfectly
  separated set (all 0, all 1, or the two classes apart on the covariate), whose maximum
  likelihood estimate is infinite, still gives finite numbers; the fit says when it is separated.
* :func:`quantiles`: the median and the 5th and 95th percentiles.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import binomtest

#: default ridge of :func:`logistic_fit`: 0.5 * RIDGE * (intercept^2 + slope^2) added to the
#: negative log-likelihood; small against the likelihood of any set of more than a few runs
RIDGE = 1e-6


def mcnemar(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value for ``b`` and ``c`` discordant pairs (1 when b + c = 0).

    ``b``: pairs where the first strategy had the event and the second not; ``c`` the reverse.
    """
    if b < 0 or c < 0:
        raise ValueError(f"discordant counts must be >= 0, got {b}, {c}")
    if b + c == 0:
        return 1.0
    return float(min(1.0, binomtest(int(b), int(b + c), 0.5).pvalue))


def paired_bootstrap_ci(
    a: ArrayLike,
    b: ArrayLike,
    n_boot: int = 2000,
    seed: int = 0,
    stat: Callable[..., Any] = np.median,
    confidence: float = 0.95,
) -> tuple[float, float]:
    """Percentile bootstrap interval of ``stat`` of the paired differences ``a - b``.

    ``a`` and ``b``: one value per operator, in the same order (same length). Each of the
    ``n_boot`` resamples draws the operators with replacement (numpy Generator seeded ``seed``,
    so the same inputs give the same interval); ``stat(samples, axis=1)`` reduces each resample.
    """
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    if d.ndim != 1 or d.size == 0:
        raise ValueError(f"need two equally long, non-empty 1-d samples, got shape {d.shape}")
    if n_boot < 1 or not 0.0 < confidence < 1.0:
        raise ValueError(f"need n_boot >= 1 and 0 < confidence < 1, got {n_boot}, {confidence}")
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, d.size, size=(n_boot, d.size))
    boot = np.asarray(stat(d[idx], axis=1), dtype=float)
    tail = 50.0 * (1.0 - confidence)
    lo, hi = np.percentile(boot, [tail, 100.0 - tail])
    return float(lo), float(hi)


class LogisticFit(NamedTuple):
    """``P(y = 1 | x) = 1 / (1 + exp(-(intercept + slope * x)))``; ``separated``: the classes are
    (quasi-)completely separated on x, so the unpenalised estimate is infinite and the numbers
    given are the ridge's (finite, but not an estimate of an effect size)."""

    intercept: float
    slope: float
    separated: bool


def separated(x: NDArray[np.float64], y: NDArray[np.float64]) -> bool:
    """Whether the 0s and the 1s of ``y`` are (quasi-)completely separated on ``x`` (one covariate):
    one class only, or every 1 at x >= every 0, or every 1 at x <= every 0."""
    ones, zeros = x[y > 0.5], x[y <= 0.5]
    if ones.size == 0 or zeros.size == 0:
        return True
    return bool(ones.min() >= zeros.max() or ones.max() <= zeros.min())


def _penalised_nll(beta: NDArray[np.float64], X: NDArray[np.float64], y: NDArray[np.float64], ridge: float) -> float:
    """Negative log-likelihood of the logistic model plus the ridge term."""
    eta = X @ beta
    return float(np.sum(np.logaddexp(0.0, eta) - y * eta) + 0.5 * ridge * beta @ beta)


def logistic_fit(
    x: ArrayLike, y: ArrayLike, ridge: float = RIDGE, tol: float = 1e-14, max_iter: int = 200
) -> LogisticFit:
    """Ridge-penalised maximum-likelihood logistic regression of ``y`` (0/1) on ``x``.

    Newton's method on the penalised negative log-likelihood (:func:`_penalised_nll`), with step
    halving so that every step lowers it; stops when the Newton decrement is below ``tol``.
    """
    xs, ys = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if xs.ndim != 1 or xs.shape != ys.shape or xs.size == 0:
        raise ValueError(f"need equally long, non-empty 1-d x and y, got {xs.shape}, {ys.shape}")
    if not np.all((ys == 0.0) | (ys == 1.0)):
        raise ValueError("y must be 0 or 1")
    if ridge <= 0.0:
        raise ValueError(f"ridge must be > 0 (it keeps a separated fit finite), got {ridge}")
    X = np.column_stack([np.ones_like(xs), xs])
    beta = np.zeros(2)
    f = _penalised_nll(beta, X, ys, ridge)
    for _ in range(max_iter):
        p = 0.5 * (1.0 + np.tanh(0.5 * (X @ beta)))  # the logistic function, without overflow
        grad = X.T @ (p - ys) + ridge * beta
        hess = (X * (p * (1.0 - p))[:, None]).T @ X + ridge * np.eye(2)
        step = np.linalg.solve(hess, grad)
        if float(grad @ step) < tol:
            break
        t = 1.0
        while _penalised_nll(beta - t * step, X, ys, ridge) > f:
            t *= 0.5
            if t < 1e-12:  # no descent left at the machine's precision: at the minimum
                return LogisticFit(float(beta[0]), float(beta[1]), separated(xs, ys))
        beta = beta - t * step
        f = _penalised_nll(beta, X, ys, ridge)
    return LogisticFit(float(beta[0]), float(beta[1]), separated(xs, ys))


def quantiles(x: Sequence[float] | NDArray[np.float64]) -> dict[str, float]:
    """``{"median", "p5", "p95"}`` of ``x`` (numpy's linear interpolation between order statistics)."""
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        raise ValueError("quantiles of an empty sample")
    p5, med, p95 = np.percentile(a, [5.0, 50.0, 95.0])
    return {"median": float(med), "p5": float(p5), "p95": float(p95)}
