"""How many seeds a claim needs (after Colas et al. 2018, "How many random seeds?"): from each arm's
per-seed returns at its final evaluation (a pair's at the furthest both reached), the 95% t
half-width of its mean at 3, 5, 10 and 20 seeds, and the seeds per arm at which Welch's test would
detect a difference with 80% power.

Both rest on the stds observed, and a std from 5 seeds is itself uncertain (its 95% chi-square
interval runs from 0.60 to 2.87 times the estimate), so the seed count comes with a bootstrap
interval over each arm's seeds. `harness seeds` prints this for two agents; `harness report` adds
it for the pairs its pairs table holds.
"""

from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import nct, norm, t

from harness import stats, store
from harness.errors import UserError, unknown
from harness.report.markdown import fmt, md_table
from harness.report.scores import at_final, rng_for, seed_scores, side_by_side

SEED_COUNTS = (3, 5, 10, 20)
LEVEL, ALPHA, POWER = 0.95, 0.05, 0.8


def half_width(std: float, n: int, level: float = LEVEL) -> float:
    """Half-width of the Student-t interval of a mean over n seeds whose std is `std`, t(0.975, n−1)·s/√n:
    how closely n seeds would pin the mean down, were the spread the one seen."""
    return float(t.ppf(0.5 + level / 2, n - 1) * std / np.sqrt(n))


def welch_power(delta: float, std_a: np.ndarray, std_b: np.ndarray, n: np.ndarray, alpha: float = ALPHA) -> np.ndarray:
    """Probability that Welch's two-sided test at `alpha` rejects, with n seeds per arm, where the means
    differ by `delta` and the arms' stds are std_a and std_b. The statistic is then noncentral t, with
    Welch-Satterthwaite's degrees of freedom and noncentrality delta / sqrt((std_a² + std_b²) / n), the
    usual approximation: it takes the degrees of freedom at the true stds, where the test estimates
    them, and so overstates the power at very few seeds (0.16 where Welch's test has 0.12 at 3 seeds,
    d = 1; within 0.01 from 8 seeds on: `tests/test_seedcount.py`). Arrays broadcast. Where both stds
    are 0 the difference is never in doubt: power 1."""
    va, vb, n = np.square(std_a), np.square(std_b), np.asarray(n, float)
    se = np.sqrt((va + vb) / n)
    with np.errstate(divide="ignore", invalid="ignore"):
        df = (va + vb) ** 2 * (n - 1) / (va**2 + vb**2)
        nc = abs(delta) / se
    crit = t.ppf(1 - alpha / 2, df)
    return np.where(se > 0, nct.sf(crit, df, nc) + nct.cdf(-crit, df, nc), 1.0)


def seeds_needed(delta: float, std_a: np.ndarray, std_b: np.ndarray, power: float = POWER,
                 alpha: float = ALPHA) -> np.ndarray:
    """The fewest seeds per arm, at least 2, at which `welch_power` reaches `power`. The search counts up
    from the normal approximation (z_{1−α/2} + z_power)²·(std_a² + std_b²) / delta², rounded down: a z
    test has more power than the t test at every n, so that start never asks for more than is needed."""
    std_a, std_b = np.broadcast_arrays(np.asarray(std_a, float), np.asarray(std_b, float))
    z = norm.ppf(1 - alpha / 2) + norm.ppf(power)
    n = np.maximum(2, np.floor(z**2 * (std_a**2 + std_b**2) / delta**2)).astype(int)
    while (short := welch_power(delta, std_a, std_b, n, alpha) < power).any():
        n = n + short
    return n


def seeds_interval(a: np.ndarray, b: np.ndarray, delta: float, rng: np.random.Generator, reps: int,
                   level: float = LEVEL) -> tuple[float, float]:
    """Percentile interval of `seeds_needed` over bootstrap resamples of each arm's seeds, drawn within
    the arm, with the difference held at `delta`: how far the count moves with the stds these few
    seeds could have shown. A resample cannot spread wider than the seeds it draws from, so the
    interval leans low: with 5 normal seeds per arm it holds the true count about 2 times in 3, not
    0.95, and where it misses, the count needed is above it (`tests/test_seedcount.py`)."""
    ra, rb = stats.stratified_resample([a, b], rng, reps)
    needed = seeds_needed(delta, np.std(ra, axis=-1, ddof=1), np.std(rb, axis=-1, ddof=1))
    lo, hi = stats.percentile_interval(needed, level)
    return float(lo), float(hi)


def cell(task: str, agent: str, step: int, x: np.ndarray) -> dict:
    """One arm on one task: its seeds, mean, std and the half-width its std gives at each of SEED_COUNTS."""
    std = float(np.std(x, ddof=1)) if len(x) > 1 else float("nan")
    return {"task": task, "agent": agent, "step": step, "n_seeds": len(x), "mean": float(np.mean(x)), "std": std,
            **{f"half_width_{n}": half_width(std, n) for n in SEED_COUNTS}}


def pair(task: str, agent: str, other: str, step: int, a: np.ndarray, b: np.ndarray, delta: float | None,
         seed: int, reps: int) -> dict:
    """Seeds per arm to detect `delta` (where None, the observed difference of means) between two arms'
    seeds on one task, with its bootstrap interval; NaN where an arm has under 2 seeds or there is no
    difference to detect."""
    diff = float(np.mean(a) - np.mean(b))
    target = diff if delta is None else delta
    row = {"task": task, "agent": agent, "other": other, "step": step, "n_agent": len(a), "n_other": len(b),
           "mean_diff": diff, "delta": target, "seeds_needed": np.nan, "needed_low": np.nan, "needed_high": np.nan}
    if len(a) < 2 or len(b) < 2 or target == 0:
        return row
    needed = seeds_needed(target, np.std(a, ddof=1), np.std(b, ddof=1))
    lo, hi = seeds_interval(a, b, target, rng_for(seed, f"seeds/{task}/{agent}/{other}/{step}"), reps)
    return row | {"seeds_needed": int(needed), "needed_low": lo, "needed_high": hi}


def final_cells(scores: pd.DataFrame) -> pd.DataFrame:
    """`cell` for every (agent, task) at its final evaluation (`report.scores.at_final`)."""
    final = at_final(scores)
    return pd.DataFrame([cell(task, agent, int(g["step"].max()), g["return"].to_numpy())
                         for (agent, task), g in final.groupby(["agent", "task"])])


def pairs(scores: pd.DataFrame, compared: list[tuple[str, str]], delta: float | None, seed: int,
          reps: int) -> pd.DataFrame:
    """`pair` for each pair on each task both have, where both stood (`report.scores.side_by_side`)."""
    return pd.DataFrame([pair(task, agent, other, step, a, b, delta, seed, reps)
                         for agent, other in compared
                         for task, (step, a, b) in side_by_side(scores, agent, other).items()])


def section(cells: pd.DataFrame, needs: pd.DataFrame, seed: int, reps: int) -> list[str]:
    """The half-widths and seed counts in markdown, with what they assume."""
    widths = md_table(["task", "agent", "step", "seeds", "mean", "std", *(f"± at {n} seeds" for n in SEED_COUNTS)],
                      [[r["task"], r["agent"], f"{r['step']:,}", r["n_seeds"], fmt(r["mean"]), fmt(r["std"]),
                        *(fmt(r[f"half_width_{n}"]) for n in SEED_COUNTS)] for _, r in cells.iterrows()])
    counts = md_table(["task", "A", "B", "step", "seeds", "A − B", "difference to detect", "seeds per arm",
                       "95% bootstrap interval"],
                      [[r["task"], r["agent"], r["other"], f"{r['step']:,}", f"{r['n_agent']} / {r['n_other']}",
                        f"{r['mean_diff']:+.1f}", fmt(abs(r["delta"])), fmt(r["seeds_needed"], 0),
                        f"{fmt(r['needed_low'], 0)}–{fmt(r['needed_high'], 0)}"] for _, r in needs.iterrows()])
    arms = sorted({int(n) for n in pd.concat([needs["n_agent"], needs["n_other"]])})
    return [widths, "",
            "± is the half-width of the 95% t interval of an arm's mean, t(0.975, n − 1) · s / √n, at n seeds, with "
            "s the std seen here.", "",
            counts, "",
            "Seeds per arm: the fewest n seeds in each arm at which Welch's test (two-sided, α = 0.05) would reject "
            f"with probability {POWER:.0%} if the true difference of means were the one to detect and each arm's std "
            "the one seen here (power from the noncentral t with Welch's degrees of freedom; at 4 seeds or fewer "
            "this can ask for one seed too few). The interval comes from bootstrapping the variance of "
            f"{' or '.join(map(str, arms))} seeds and is itself rough: each arm's seeds resampled {reps:,} times "
            f"(rng seed {seed}), both stds recomputed with the difference held fixed, and the 2.5 and 97.5 "
            "percentiles of the seeds needed. A resample cannot spread wider than the seeds it draws from, so the "
            "interval leans low: with 5 seeds per arm it held the true count about 2 times in 3 in simulation, "
            "and where it missed, more seeds were needed than its upper end.", ""]


def compare(directory: Path, agent: str, other: str, task: str | None, delta: float | None, seed: int = 0,
            reps: int = 2000) -> list[str]:
    """`harness seeds`: `agent` against `other` on `task` (every task both have, where None) from a
    results folder, in the lines `section` writes; a UserError on input it cannot answer."""
    if delta is not None and (delta == 0 or not np.isfinite(delta)):
        raise UserError(f"--delta must be a nonzero difference of mean returns, got {delta:g}")
    scores = seed_scores(store.load(directory))
    if scores.empty:
        raise UserError(f"no evaluations under {directory}")
    names = sorted(scores["agent"].unique())
    for name in (agent, other):
        if name not in names:
            raise unknown("agent", name, names)
    if agent == other:
        raise UserError(f"--a and --b are both {agent}; give two agents")
    both = side_by_side(scores, agent, other)
    if not both:
        raise UserError(f"{agent} and {other} share no task in {directory}")
    if task is not None:
        if task not in both:
            raise unknown("task", task, sorted(both))
        both = {task: both[task]}
    for name, (step, a, b) in both.items():
        for arm, x in ((agent, a), (other, b)):
            if len(x) < 2:
                raise UserError(f"{arm} on {name} has {len(x)} seed at step {step:,}; a std and Welch's test need "
                                "at least 2 a side")
        if delta is None and np.mean(a) == np.mean(b):
            raise UserError(f"{agent} and {other} have the same mean on {name}; give --delta, the difference to "
                            "detect")
    cells = pd.DataFrame([cell(name, arm, step, x) for name, (step, a, b) in both.items()
                          for arm, x in ((agent, a), (other, b))])
    needs = pd.DataFrame([pair(name, agent, other, step, a, b, delta, seed, reps)
                          for name, (step, a, b) in both.items()])
    return [f"{agent} (A) against {other} (B) in {directory}, at the furthest evaluation both reached on each task.",
            "", *section(cells, needs, seed, reps)]
