"""The band a report draws around a mean across seeds (--band), and where it has no width."""

import numpy as np
import pandas as pd
import scipy.stats

BANDS = {
    "ci": "95% Student-t CI of the mean across seeds",
    "std": "± 1 std across seeds",
    "minmax": "min to max across seeds",
    "none": "no band",
}


def band_name(band: str) -> str:
    return BANDS[band]


def curve(g: pd.DataFrame, column: str, band: str) -> pd.DataFrame:
    """Mean across seeds per step, with the report's band around it (`BANDS`).

    'ci' is a Student-t interval, mean ± t(0.975, n-1)·s/√n: with 5 seeds a percentile bootstrap of
    the mean undercovers (it cannot be wider than the seeds' own spread allows), t does not."""
    rows = []
    for step, s in g.groupby("step"):
        x = s[column].dropna().to_numpy()
        if len(x) == 0:
            continue
        m = float(np.mean(x))
        if band == "std" and len(x) > 1:
            sd = float(np.std(x, ddof=1))
            lo, hi = m - sd, m + sd
        elif band == "ci" and len(x) > 1:
            half = float(scipy.stats.t.ppf(0.975, len(x) - 1) * np.std(x, ddof=1) / np.sqrt(len(x)))
            lo, hi = m - half, m + half
        elif band == "minmax":
            lo, hi = float(np.min(x)), float(np.max(x))
        else:
            lo, hi = m, m
        rows.append({"step": step, "mean": m, "lo": lo, "hi": hi, "n": len(x)})
    out = pd.DataFrame(rows, columns=["step", "mean", "lo", "hi", "n"])
    # Where no step has a value (an agent whose Q is NaN throughout), numbers still: matplotlib
    # cannot draw empty columns of no type.
    return out if rows else out.astype(float)


def one_seed(c: pd.DataFrame, band: str) -> bool:
    """Whether a `curve` has a step one seed alone reached: there a 'std' or 'ci' band has no width,
    and its figure must say so rather than look certain."""
    return band in ("std", "ci") and bool((c["n"] < 2).any())


def bandless(scores: pd.DataFrame, band: str) -> list[str]:
    """The learning curves ('agent on task') that `one_seed` finds, for report.md's caption."""
    return [f"{agent} on {task}" for (agent, task), g in scores.groupby(["agent", "task"])
            if one_seed(curve(g, "return", band), band)]


def bandless_note(cells: list[str]) -> str:
    """A caption's clause for `bandless` curves: named where they are few, counted where many."""
    if not cells:
        return ""
    named = ", ".join(cells) if len(cells) <= 3 else f"{len(cells)} curves"
    return f"; no band where one seed alone was evaluated ({named})"
