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
# Fewer seeds than this give a std or a t interval no band: from two seeds a t interval is ±12.7
# times their half-difference, and either is a guess at a spread that two points cannot show.
MIN_BAND_SEEDS = 3


def band_name(band: str) -> str:
    return BANDS[band]


def curve(g: pd.DataFrame, column: str, band: str) -> pd.DataFrame:
    """Mean across seeds per step, with the report's band around it (`BANDS`).

    'ci' is a Student-t interval, mean ± t(0.975, n-1)·s/√n: with 5 seeds a percentile bootstrap of
    the mean undercovers (it cannot be wider than the seeds' own spread allows), t does not. Where
    fewer than MIN_BAND_SEEDS seeds were evaluated, 'std' and 'ci' have no width (`few_seeds`)."""
    rows = []
    for step, s in g.groupby("step"):
        x = s[column].dropna().to_numpy()
        if len(x) == 0:
            continue
        m = float(np.mean(x))
        if band == "std" and len(x) >= MIN_BAND_SEEDS:
            sd = float(np.std(x, ddof=1))
            lo, hi = m - sd, m + sd
        elif band == "ci" and len(x) >= MIN_BAND_SEEDS:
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


def few_seeds(c: pd.DataFrame, band: str) -> bool:
    """Whether a `curve` has a step fewer than MIN_BAND_SEEDS seeds reached: there a 'std' or 'ci'
    band has no width, and its figure must say so rather than look certain."""
    return band in ("std", "ci") and bool((c["n"] < MIN_BAND_SEEDS).any())


def bandless(scores: pd.DataFrame, band: str) -> list[str]:
    """The learning curves ('agent on task') that `few_seeds` finds, for report.md's caption."""
    return [f"{agent} on {task}" for (agent, task), g in scores.groupby(["agent", "task"])
            if few_seeds(curve(g, "return", band), band)]


def bandless_note(cells: list[str], seeds_drawn: bool = False) -> str:
    """A caption's clause for `bandless` curves: named where they are few, counted where many;
    `seeds_drawn` where the figure draws each of their seeds instead."""
    if not cells:
        return ""
    named = ", ".join(cells) if len(cells) <= 3 else f"{len(cells)} curves"
    instead = ": each seed's line instead" if seeds_drawn else ""
    return f"; no band where fewer than {MIN_BAND_SEEDS} seeds were evaluated{instead} ({named})"
