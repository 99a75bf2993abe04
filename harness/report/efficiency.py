"""The Sample efficiency section: the IQM of the normalised score across tasks and seeds against steps."""

import pandas as pd
from matplotlib.figure import Figure

from harness import stats
from harness.report.builtin import ordered
from harness.report.context import Context
from harness.report.markdown import image, md_text
from harness.report.normalisation import Normalisation
from harness.report.pooling import mark, shared_tasks
from harness.report.scores import rng_for, task_scores
from harness.report.style import Style, agent_entries, figure_text, finish_axis, legend, one_axes


def iqm_curve(scores: pd.DataFrame, agent: str, norm: Normalisation, seed: int, reps: int) -> pd.DataFrame:
    """IQM over tasks and seeds of the normalised score at each step every one of the agent's tasks was evaluated at."""
    d = scores[scores["agent"] == agent]
    steps = set.intersection(*(set(g["step"]) for _, g in d.groupby("task")))
    rows = []
    for step in sorted(steps):
        at = d[d["step"] == step]
        arrays = list(task_scores(at, agent, norm).values())
        point, lo, hi = stats.stratified_ci(arrays, stats.aggregate_iqm, rng_for(seed, f"iqm/{agent}/{step}"), reps)
        rows.append({"step": step, "iqm": point, "lo": lo, "hi": hi})
    return pd.DataFrame(rows)


def sample_efficiency_figure(scores: pd.DataFrame, norm: Normalisation, seed: int, reps: int, style: Style) -> Figure:
    """IQM across tasks against steps: how fast each agent gets good, not only where it ends."""
    fig = Figure(figsize=(6.4, 4.8), layout="constrained")
    ax = fig.subplots()
    agents = ordered(scores["agent"].unique())
    for agent in agents:
        c = iqm_curve(scores, agent, norm, seed, reps)
        ax.plot(c["step"], c["iqm"], color=style.color(agent), lw=1.8)
        ax.fill_between(c["step"], c["lo"], c["hi"], color=style.color(agent), alpha=0.2, lw=0)
    finish_axis(ax, "IQM across tasks and seeds (95% stratified bootstrap CI)",
                "IQM of " + figure_text(norm.label(set(scores["task"]))))
    ax.set_xlabel("environment steps")
    legend(one_axes(fig, ax), [agent_entries(agents, style)])
    return fig


def section(ctx: Context) -> list[str]:
    if ctx.evals.empty:
        return []
    pooled = shared_tasks(ctx.scores[ctx.scores["task"].isin(list(ctx.norm.anchors))])
    if pooled.scores.empty:
        return ["### Sample efficiency", "", md_text(ctx.norm.text()), ""]
    fig = sample_efficiency_figure(pooled.scores, ctx.norm, ctx.seed, ctx.reps, ctx.style)
    mark(fig, pooled.note)
    return ["### Sample efficiency", "", image(ctx.figure(fig, "sample_efficiency"), "IQM against steps"), "",
            f"IQM of {md_text(ctx.norm.label(set(pooled.scores['task'])))} at each step where all of an agent's tasks were evaluated; band: 95% "
            f"percentile interval of a stratified bootstrap ({ctx.reps:,} resamples), as in the aggregates."
            + (f" {md_text(pooled.note)}" if pooled.note else "") + md_text(ctx.norm.omitted()), ""]
