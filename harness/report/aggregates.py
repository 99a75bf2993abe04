"""The Aggregates section: IQM, mean, median and optimality gap across tasks, and the probability
that one agent's run beats another's: the aggregates on each task's normalised score
(`normalisation`), the probability within each task on returns."""

import numpy as np
import pandas as pd

from harness import stats
from harness.report.builtin import ordered
from harness.report.context import Context
from harness.report.markdown import md_table, md_text
from harness.report.normalisation import Normalisation
from harness.report.pooling import shared_tasks
from harness.report.scores import rng_for, side_by_side, snapshots, task_returns, task_scores

POI_INTERVAL = ("a score interval (Newcombe 2006, method 5) rather than a bootstrap: at 5 seeds a side a percentile "
                "bootstrap collapses to [1, 1] once no runs overlap and then seldom covers, where this one stays near "
                "95% (`tests/test_stats.py` measures both; it fell to 0.88 where one side's spread was ten times the "
                "other's). With 5 runs a side all above the other's, it reads about [0.64, 1] on one task.")


def pooled_runs(scores: pd.DataFrame, norm: Normalisation) -> list[tuple[str, str, list[np.ndarray]]]:
    """(budget, agent, each task's run scores in the order of the tasks' names) of every aggregate.

    An agent is aggregated at a budget only if every task it has data on reached that budget, so
    that a budget's numbers never silently average over fewer tasks than 'final'. Tasks without
    anchors (`norm.left_out`) are in none."""
    scores = scores[scores["task"].isin(list(norm.anchors))]
    all_tasks = {a: set(scores.loc[scores["agent"] == a, "task"]) for a in scores["agent"].unique()}
    out = []
    for label, vals in snapshots(scores).items():
        for agent in ordered(vals["agent"].unique()):
            per_task = task_scores(vals, agent, norm)
            if set(per_task) == all_tasks[agent]:
                out.append((label, agent, [per_task[t] for t in sorted(per_task)]))
    return out


def aggregate_table(scores: pd.DataFrame, norm: Normalisation, seed: int, reps: int) -> pd.DataFrame:
    """IQM, mean, median, optimality gap over tasks with stratified bootstrap 95% CIs, per budget and
    agent, of the runs `pooled_runs` gives."""
    rows = []
    for label, agent, arrays in pooled_runs(scores, norm):
        for metric, fn in stats.AGGREGATES.items():
            point, lo, hi = stats.stratified_ci(arrays, fn, rng_for(seed, f"agg/{label}/{agent}/{metric}"), reps)
            rows.append({"budget": label, "agent": agent, "metric": metric, "value": point, "ci_low": lo,
                         "ci_high": hi, "n_tasks": len(arrays), "n_runs": sum(len(a) for a in arrays)})
    return pd.DataFrame(rows, columns=["budget", "agent", "metric", "value", "ci_low", "ci_high", "n_tasks", "n_runs"])


SIMULATED = ("at 5 tasks × 5 seeds the mean's interval covered about 0.89 and the median's 0.86 in simulation "
             "(`tests/test_stats.py`).")


def coverage_text(seeds: list[int]) -> str:
    """Why the aggregates' intervals cover less often than 95%, at the report's own seeds a task
    (`seeds`: the runs each task of an agent at a budget pools), as a resample keeps (n − 1)/n of a
    task's variance at n seeds; the coverage measured in simulation is at 5 tasks × 5 seeds."""
    few, most = min(seeds), max(seeds)
    if few == most:
        return (f"With {few} seeds a task they cover less often than 95%: resampling {few} seeds scales each task's "
                f"variance by ({few} − 1)/{few} and takes no account of the spread being estimated from {few}; "
                f"{SIMULATED}")
    return (f"With {few}–{most} seeds a task they cover less often than 95%: resampling n seeds scales a task's "
            f"variance by (n − 1)/n, ({few} − 1)/{few} to ({most} − 1)/{most} here, and takes no account of the "
            f"spread being estimated from n; {SIMULATED}")


def improvement_table(scores: pd.DataFrame, pairs: list[tuple[str, str]]) -> pd.DataFrame:
    """P(agent > other) for each pair over the tasks both have, with score intervals: at
    `final`, each task at the furthest step both sides reached; at a budget, where both reached it.
    Runs are compared within a task, on returns: no task needs anchors for it."""
    cols = ["budget", "agent", "other", "probability", "ci_low", "ci_high", "n_tasks"]
    rows = []
    for label, vals in snapshots(scores).items():
        for agent, other in pairs:
            if label == "final":
                both = [(a, b) for _, a, b in side_by_side(scores, agent, other).values()]
            else:
                mine, theirs = task_returns(vals, agent), task_returns(vals, other)
                both = [(mine[t], theirs[t]) for t in sorted(set(mine) & set(theirs))]
            if not both:
                continue
            p, lo, hi = stats.probability_of_improvement_ci([a for a, _ in both], [b for _, b in both])
            rows.append({"budget": label, "agent": agent, "other": other, "probability": p, "ci_low": lo,
                         "ci_high": hi, "n_tasks": len(both)})
    return pd.DataFrame(rows, columns=cols)


def lines(agg: pd.DataFrame, poi: pd.DataFrame, reps: int, norm: Normalisation, tasks: set[str],
          seeds: list[int], pooled: str = "") -> list[str]:
    """The section's markdown: which score the aggregates take, one table of aggregates per budget,
    then the probabilities of improvement; `seeds` are the runs each task of an agent at a budget
    pools (`pooled_runs`), none where nothing is aggregated, and `pooled` says which tasks the
    aggregates pool where not every task of every agent (`pooling`)."""
    score = md_text(norm.label(tasks))
    coverage = f"{coverage_text(seeds)} " if seeds else ""
    out = ["## Aggregates across tasks", "", md_text(norm.text()), "",
           f"On that score ({score}), by rliable's definitions: the mean and the median across tasks are of the per-task "
           "mean scores, IQM and the optimality gap pool every run of every task. 95% percentile CIs from a "
           f"stratified bootstrap ({reps:,} resamples, seeds resampled within each task). "
           f"{coverage}Optimality gap: "
           "mean of max(0, 1 − score), lower is better. A budget row appears only where every task of that "
           "agent reached the budget.", ""]
    if pooled:
        out += [md_text(pooled), ""]
    metrics = list(stats.AGGREGATES)
    for label, g in agg.groupby("budget", sort=False):
        rows = []
        for agent, a in g.groupby("agent", sort=False):
            by = a.set_index("metric")
            rows.append([md_text(agent),
                         *(f"{by.at[m, 'value']:.3f} [{by.at[m, 'ci_low']:.3f}, {by.at[m, 'ci_high']:.3f}]"
                           for m in metrics), int(a["n_tasks"].iloc[0]), int(a["n_runs"].iloc[0])])
        title = "At the final evaluation" if label == "final" else f"At {label} steps"
        out += [f"### {title}", "", f"Score: {score}.", "",
                md_table(["agent", *metrics, "tasks", "runs"], rows), ""]
    if len(poi):
        pairs, budgets = len(poi[["agent", "other"]].drop_duplicates()), poi["budget"].nunique()
        out += ["### Probability of improvement", "",
                "P(a run of A scores higher than a run of B), averaged over the tasks both have, each on its "
                "returns, with or without anchors (ties count ½; at "
                "`final`, each task at the furthest step both reached); "
                f"above 0.5 favours A. 95% CIs from {POI_INTERVAL} The table makes {len(poi)} "
                f"comparison{'s' if len(poi) != 1 else ''} ({pairs} pair{'s' if pairs != 1 else ''}, "
                f"{budgets} budget{'s' if budgets != 1 else ''}; a pair appears at a budget only where both "
                "reached it): an interval that leaves out 0.5 somewhere among them is less telling than one alone.",
                "",
                md_table(["budget", "A", "B", "P(A > B)", "95% CI", "tasks"],
                         [[r.budget, md_text(r.agent), md_text(r.other), f"{r.probability:.3f}",
                           f"[{r.ci_low:.3f}, {r.ci_high:.3f}]", r.n_tasks] for r in poi.itertuples()]), ""]
    return out


def section(ctx: Context) -> list[str]:
    if ctx.final.empty:
        return []
    pooled = shared_tasks(ctx.final[ctx.final["task"].isin(list(ctx.norm.anchors))])
    agg = aggregate_table(pooled.scores, ctx.norm, ctx.seed, ctx.reps)
    seeds = [len(runs) for _, _, arrays in pooled_runs(pooled.scores, ctx.norm) for runs in arrays]
    poi = improvement_table(ctx.final, ctx.pairs)
    ctx.tables |= {"aggregates": agg, "probability_of_improvement": poi}
    return lines(agg, poi, ctx.reps, ctx.norm, set(pooled.scores["task"]), seeds, pooled.note)
