"""The Performance profile section: the fraction of runs whose final score exceeds each τ."""

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from harness import stats
from harness.report.builtin import ordered
from harness.report.context import Context
from harness.report.markdown import image, md_text
from harness.report.pooling import mark, shared_tasks
from harness.report.scores import at_final, rng_for, task_scores
from harness.report.style import Style, figure_text, legend, one_axes


def profile_figure(values: pd.DataFrame, seed: int, reps: int, style: Style) -> Figure:
    """The whole distribution of final scores, which a single aggregate number hides."""
    taus = np.linspace(0.0, 1.0, 101)
    fig = Figure(figsize=(6.4, 4.8), layout="constrained")
    ax = fig.subplots()
    entries = []
    for agent in ordered(values["agent"].unique()):
        per_task = task_scores(values, agent)
        point, lo, hi = stats.performance_profile([per_task[t] for t in sorted(per_task)], taus,
                                                  rng_for(seed, f"profile/{agent}"), reps)
        ax.plot(taus, point, color=style.color(agent), lw=1.8)
        ax.fill_between(taus, lo, hi, color=style.color(agent), alpha=0.2, lw=0)
        count = f"{len(per_task)} task{'s' if len(per_task) != 1 else ''}"
        entries.append((Line2D([], [], color=style.color(agent), lw=2), figure_text(f"{agent} ({count})")))
    ax.set_xlabel(r"normalized score $\tau$ (return / 1000)")
    ax.set_ylabel(r"fraction of runs with score > $\tau$")
    ax.set_title("Performance profile at the final evaluation (95% stratified bootstrap CI)")
    ax.set_xlim(0, 1)
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    legend(one_axes(fig, ax), [entries])
    return fig


def section(ctx: Context) -> list[str]:
    if ctx.final.empty:
        return []
    pooled = shared_tasks(ctx.final)
    fig = profile_figure(at_final(pooled.scores), ctx.seed, ctx.reps, ctx.style)
    mark(fig, pooled.note)
    return ["### Performance profile", "", image(ctx.figure(fig, "performance_profile"), "performance profile"), "",
            "Fraction of runs (averaged over tasks) whose final score exceeds τ; band: 95% percentile interval "
            f"of a stratified bootstrap ({ctx.reps:,} resamples)."
            + (f" {md_text(pooled.note)}" if pooled.note else ""), ""]
