"""The section on each pair task by task: both sides' IQM, the difference of means and P(A > B) on
each task, where both stood."""

import pandas as pd

from harness import stats
from harness.report.aggregates import POI_INTERVAL
from harness.report.context import Context
from harness.report.markdown import md_table, md_text
from harness.report.scores import rng_for, side_by_side


def pairs_table(scores: pd.DataFrame, pairs: list[tuple[str, str]], seed: int, reps: int) -> pd.DataFrame:
    """Each pair task by task where both stood (`scores.side_by_side`): both sides' IQM with a percentile
    bootstrap interval over seeds, the difference of means with a Welch t interval, and P(A > B)."""
    cols = ["task", "agent", "other", "step", "n_agent", "n_other", "iqm_agent", "iqm_agent_low", "iqm_agent_high",
            "iqm_other", "iqm_other_low", "iqm_other_high", "mean_diff", "diff_low", "diff_high", "probability",
            "p_low", "p_high"]
    rows = []
    for agent, other in pairs:
        for task, (step, a, b) in side_by_side(scores, agent, other).items():
            row = {"task": task, "agent": agent, "other": other, "step": step, "n_agent": len(a), "n_other": len(b)}
            for side, name, x in (("agent", agent, a), ("other", other, b)):
                # Drawn per cell and step, not per pair: a cell shows one interval in every row.
                rng = rng_for(seed, f"pair-iqm/{task}/{name}/{step}")
                lo, hi = stats.bootstrap_ci(x, stats.iqm, rng, reps)
                row |= {f"iqm_{side}": float(stats.iqm(x)), f"iqm_{side}_low": lo, f"iqm_{side}_high": hi}
            lo, hi = stats.welch_interval(a, b)
            row |= {"mean_diff": float(a.mean() - b.mean()), "diff_low": lo, "diff_high": hi}
            p, lo, hi = stats.probability_of_improvement_ci([a], [b])
            rows.append(row | {"probability": p, "p_low": lo, "p_high": hi})
    return pd.DataFrame(rows, columns=cols)


def lines(pairs: pd.DataFrame) -> list[str]:
    """The section's markdown; nothing where no pair is compared."""
    if pairs.empty:
        return []

    def interval(point: float, lo: float, hi: float, digits: int = 1) -> str:
        return f"{point:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"

    rows = [[md_text(r.task), md_text(r.agent), md_text(r.other), f"{r.step:,}", f"{r.n_agent} / {r.n_other}",
             interval(r.iqm_agent, r.iqm_agent_low, r.iqm_agent_high),
             interval(r.iqm_other, r.iqm_other_low, r.iqm_other_high),
             interval(r.mean_diff, r.diff_low, r.diff_high), interval(r.probability, r.p_low, r.p_high, 2)]
            for r in pairs.itertuples()]
    n = len(pairs)
    return ["### Each pair, task by task", "",
            "At the furthest step both sides reached, in return (not / 1000). IQM with a 95% percentile bootstrap "
            "interval over seeds: with 5 seeds it covers about 0.9 of the time, not 0.95 (`tests/test_stats.py` "
            "measures it). A − B is the difference of mean returns with a 95% Welch t interval, which keeps its coverage "
            "at 5 seeds a side. P(A > B) on that task alone, with " + POI_INTERVAL + " "
            f"The table makes {n} comparison{'s' if n != 1 else ''}: were A and B alike everywhere, about "
            f"{0.05 * n:.2g} of its A − B intervals would still leave out 0 by chance alone.", "",
            md_table(["task", "A", "B", "step", "seeds", "IQM of A", "IQM of B", "A − B (mean)", "P(A > B)"], rows),
            ""]


def section(ctx: Context) -> list[str]:
    if ctx.final.empty:
        return []
    by_task = pairs_table(ctx.final, ctx.pairs, ctx.seed, ctx.reps)
    ctx.tables["pairs"] = by_task
    return lines(by_task)
