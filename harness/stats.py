"""Aggregate statistics for few-seed RL results, after Agarwal et al. (2021), "Deep RL at the edge
of the statistical precipice": IQM, optimality gap, probability of improvement, performance
profiles, and percentile bootstrap intervals that resample runs *within* each task (stratified);
the probability of improvement takes a score interval instead, which keeps its coverage at 5 seeds.

Scores come as one 1-D array of run scores per task (tasks may have different numbers of runs).
Every random draw takes a numpy Generator, so a report made twice from the same data is identical.
"""

from collections.abc import Callable

import numpy as np
from scipy.stats import norm, trim_mean, ttest_ind, ttest_rel

Statistic = Callable[..., np.ndarray]


def iqm(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Interquartile mean: the mean of the middle 50% (robust to a few outlier seeds, unlike the mean)."""
    return trim_mean(x, 0.25, axis=axis)


def optimality_gap(x: np.ndarray, axis: int = -1, gamma: float = 1.0) -> np.ndarray:
    """Mean shortfall below `gamma`: mean of max(0, gamma - x); scores above gamma earn nothing extra."""
    return np.mean(np.maximum(0.0, gamma - np.asarray(x)), axis=axis)


def mean(x: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(x, axis=axis)


def median(x: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.median(x, axis=axis)


# Aggregates over tasks, by rliable's definitions: the mean and the median are of the per-task
# mean scores (each task weighs the same however many runs it has); IQM and the optimality gap
# pool every run of every task. Each takes one array of run scores per task (`[..., runs]`, so
# that bootstrap resamples `[reps, runs]` go through in one call).
def aggregate_iqm(tasks: list[np.ndarray]) -> np.ndarray:
    return iqm(np.concatenate(tasks, axis=-1), axis=-1)


def aggregate_optimality_gap(tasks: list[np.ndarray]) -> np.ndarray:
    return optimality_gap(np.concatenate(tasks, axis=-1), axis=-1)


def aggregate_mean(tasks: list[np.ndarray]) -> np.ndarray:
    return np.mean([np.mean(t, axis=-1) for t in tasks], axis=0)


def aggregate_median(tasks: list[np.ndarray]) -> np.ndarray:
    return np.median([np.mean(t, axis=-1) for t in tasks], axis=0)


Aggregate = Callable[[list[np.ndarray]], np.ndarray]
AGGREGATES: dict[str, Aggregate] = {"IQM": aggregate_iqm, "mean": aggregate_mean, "median": aggregate_median,
                                    "optimality gap": aggregate_optimality_gap}


def welch_z(mean_a: float, std_a: float, n_a: int, mean_b: float, std_b: float, n_b: int) -> float:
    """Difference of two means over its combined standard error, sqrt(s_a^2/n_a + s_b^2/n_b).

    The report puts this beside each published number so that "agrees" and "differs" rest on the
    spreads, not on the means alone. NaN where either side has no std or fewer than 2 seeds: a
    single published seed says nothing about its spread.
    """
    if n_a < 2 or n_b < 2 or not (np.isfinite(std_a) and np.isfinite(std_b)):
        return float("nan")
    se = np.sqrt(std_a**2 / n_a + std_b**2 / n_b)
    return float((mean_a - mean_b) / se) if se > 0 else float("nan")


def welch_interval(a: np.ndarray, b: np.ndarray, level: float = 0.95) -> tuple[float, float]:
    """Student-t interval of mean(a) - mean(b) with Welch's degrees of freedom: unlike a percentile
    bootstrap, it keeps its nominal coverage with 5 seeds a side (`tests/test_stats.py`). NaN with
    fewer than 2 runs a side."""
    if len(a) < 2 or len(b) < 2:
        return float("nan"), float("nan")
    ci = ttest_ind(np.asarray(a, float), np.asarray(b, float), equal_var=False).confidence_interval(level)
    return float(ci.low), float(ci.high)


def paired_interval(a: np.ndarray, b: np.ndarray, level: float = 0.95) -> tuple[float, float]:
    """Student-t interval of mean(a - b) over pairs (a[i], b[i]): the runs of one seed under two
    settings. Seeds are independent draws, so their pairs are too; where both runs of a seed share
    its random streams (initial weights, warm-up, environment starts) and so move together, this
    interval is narrower than Welch's. Where one side's seeds fail now and then it is too narrow,
    more so than Welch's (tests/test_stats.py). NaN with fewer than 2 pairs."""
    if len(a) < 2:
        return float("nan"), float("nan")
    diff = np.asarray(a, float) - np.asarray(b, float)
    if np.ptp(diff) == 0:  # identical runs (every arm before its first update): the interval is the point
        return float(diff[0]), float(diff[0])
    ci = ttest_rel(np.asarray(a, float), np.asarray(b, float)).confidence_interval(level)
    return float(ci.low), float(ci.high)


def percentile_interval(samples: np.ndarray, level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """The central `level` interval of bootstrap samples along axis 0."""
    tail = 100 * (1 - level) / 2
    lo, hi = np.percentile(samples, [tail, 100 - tail], axis=0)
    return lo, hi


def bootstrap_ci(x: np.ndarray, statistic: Statistic, rng: np.random.Generator, reps: int = 2000,
                 level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap interval of `statistic` over the runs in `x` (one task, or one step)."""
    x = np.asarray(x, dtype=float)
    samples = statistic(x[rng.integers(0, len(x), size=(reps, len(x)))], axis=-1)
    lo, hi = percentile_interval(samples, level)
    return float(lo), float(hi)


def stratified_resample(scores: list[np.ndarray], rng: np.random.Generator, reps: int) -> list[np.ndarray]:
    """`reps` resamples of every task's runs, each drawn with replacement from that task only: [reps, n_task]."""
    out = []
    for s in scores:
        s = np.asarray(s, dtype=float)
        out.append(s[rng.integers(0, len(s), size=(reps, len(s)))])
    return out


def stratified_ci(scores: list[np.ndarray], aggregate: Aggregate, rng: np.random.Generator, reps: int = 2000,
                  level: float = 0.95) -> tuple[float, float, float]:
    """An aggregate over tasks (one of AGGREGATES), with a stratified bootstrap interval: (point, lo, hi)."""
    point = aggregate([np.asarray(s, dtype=float) for s in scores])
    samples = aggregate(stratified_resample(scores, rng, reps))
    lo, hi = percentile_interval(samples, level)
    return float(point), float(lo), float(hi)


def _p_greater(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) over all pairs of the last axis, ties counting 1/2 (the Mann-Whitney U over n*m)."""
    diff = x[..., :, None] - y[..., None, :]
    return ((diff > 0) + 0.5 * (diff == 0)).mean(axis=(-2, -1))


def probability_of_improvement(x: list[np.ndarray], y: list[np.ndarray]) -> float:
    """Average over tasks of P(X_m > Y_m): the chance a run of X beats a run of Y on a random task."""
    return float(np.mean([_p_greater(np.asarray(a, float), np.asarray(b, float)) for a, b in zip(x, y, strict=True)]))


def _mann_whitney_variance(theta: np.ndarray, m: int, n: int) -> np.ndarray:
    """Variance of the Mann-Whitney estimate of P(X > Y) = theta from m and n runs: Hanley and McNeil's
    (1982) form with both sample sizes replaced by their mean, as Newcombe (2006) does, so that it is
    the same for P(X > Y) and P(Y > X)."""
    size = (m + n) / 2
    return theta * (1 - theta) / (m * n) * ((2 * size - 1) - 3 * (size - 1) / ((2 - theta) * (1 + theta)))


_THETA = np.linspace(0.0, 1.0, 100_001)


def probability_of_improvement_ci(x: list[np.ndarray], y: list[np.ndarray],
                                  level: float = 0.95) -> tuple[float, float, float]:
    """Probability of improvement with a score interval: every P whose distance from the estimate is
    within z standard errors, the standard error taken at that P (Newcombe 2006, "Confidence intervals
    for an effect size measure based on the Mann-Whitney statistic. Part 2", method 5). Over several
    tasks the estimate is a mean of independent per-task estimates, so its variance is the sum of
    theirs over the number of tasks squared, each taken at the same P. A percentile bootstrap, as
    rliable uses, collapses to [1, 1] once no runs overlap and then almost never covers the truth
    with 5 seeds; this one keeps near its level, and falls to about 0.88 of 0.95 only where one side's
    spread is ten times the other's (tests/test_stats.py measures each)."""
    p = probability_of_improvement(x, y)
    z = norm.ppf(0.5 + level / 2)
    variance = sum(_mann_whitney_variance(_THETA, len(a), len(b)) for a, b in zip(x, y, strict=True)) / len(x) ** 2
    inside = _THETA[(p - _THETA) ** 2 <= z ** 2 * variance]
    return p, round(float(inside.min()), 5), round(float(inside.max()), 5)  # the grid's resolution


def _profile(scores: list[np.ndarray], taus: np.ndarray) -> np.ndarray:
    """Mean over tasks of the fraction of runs scoring above each tau (each task weighs the same)."""
    return np.mean([(np.asarray(s)[..., None] > taus).mean(axis=-2) for s in scores], axis=0)


def performance_profile(scores: list[np.ndarray], taus: np.ndarray, rng: np.random.Generator, reps: int = 2000,
                        level: float = 0.95) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fraction of runs with score > tau for each tau, with a stratified bootstrap band: (point, lo, hi)."""
    point = _profile([np.asarray(s, dtype=float) for s in scores], taus)
    samples = _profile(stratified_resample(scores, rng, reps), taus)
    lo, hi = percentile_interval(samples, level)
    return point, lo, hi
