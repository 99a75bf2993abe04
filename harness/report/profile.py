"""The Performance profile section: the fraction of runs whose final score exceeds each τ."""

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from harness import stats
from harness.report.builtin import ordered
from harness.report.context import Context
from harness.report.markdown import image, md_text
from harness.report.normalisation import Normalisation
from harness.report.pooling import mark, shared_tasks
from harness.report.scores import at_final, rng_for, task_scores
from harness.report.style import Style, figure_text, legend, one_axes

TAU_STEP = 0.05  # the profile's τ axis ends at a multiple of this, one past the best run


def profile_figure(values: pd.DataFrame, norm: Normalisation, seed: int, reps: int, style: Style) -> Figure:
    """The whole distribution of final scores, which a single aggregate number hides. τ runs from 0
    to just past the best run, where every curve has reached 0 (at most 1 where every task's anchors
    bound its returns); with more than MANY agents only the baseline keeps its band
    (`Style.emphasised`), so that the lines stay readable."""
    tasks = set(values["task"])
    best = max((float(norm.scores(t, g["return"].to_numpy()).max()) for t, g in values.groupby("task")), default=1.0)
    top = max(TAU_STEP, np.ceil(best / TAU_STEP + 1) * TAU_STEP)
    top = min(1.0, top) if norm.bounded(tasks) else top
    taus = np.linspace(0.0, top, 101)
    fig = Figure(figsize=(6.4, 4.8), layout="constrained")
    ax = fig.subplots()
    agents = ordered(values["agent"].unique())
    heavy = style.emphasised(agents)
    entries = []
    for agent in agents:
        per_task = task_scores(values, agent, norm)
        point, lo, hi = stats.performance_profile([per_task[t] for t in sorted(per_task)], taus,
                                                  rng_for(seed, f"profile/{agent}"), reps)
        ax.plot(taus, point, color=style.color(agent), lw=2.6 if agent == heavy else 1.6,
                zorder=3 if agent == heavy else 2)
        if heavy is None or agent == heavy:
            ax.fill_between(taus, lo, hi, color=style.color(agent), alpha=0.2, lw=0)
        count = f"{len(per_task)} task{'s' if len(per_task) != 1 else ''}"
        entries.append((Line2D([], [], color=style.color(agent), lw=3 if agent == heavy else 2),
                        f"{style.label(agent)} ({count})"))
    ax.set_xlabel(r"normalized score $\tau$ (" + figure_text(norm.label(tasks)) + ")")
    ax.set_ylabel(r"fraction of runs with score > $\tau$")
    bands = "95% stratified bootstrap CI" + (f" of {heavy} alone" if heavy else "")
    ax.set_title(f"Performance profile at the final evaluation ({figure_text(bands)})")
    ax.set_xlim(0, top)
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    legend(one_axes(fig, ax), [entries])
    return fig


def section(ctx: Context) -> list[str]:
    if ctx.final.empty:
        return []
    pooled = shared_tasks(ctx.final[ctx.final["task"].isin(list(ctx.norm.anchors))])
    if pooled.scores.empty:
        return ["### Performance profile", "", md_text(ctx.norm.text()), ""]
    final = at_final(pooled.scores)
    fig = profile_figure(final, ctx.norm, ctx.seed, ctx.reps, ctx.style)
    mark(fig, pooled.note)
    heavy = ctx.style.emphasised(final["agent"].unique())
    return ["### Performance profile", "", image(ctx.figure(fig, "performance_profile"), "performance profile"), "",
            f"Fraction of runs (averaged over tasks) whose final score ({md_text(ctx.norm.label(set(final['task'])))}) "
            "exceeds τ, with τ up to just past the best "
            f"run; band: 95% percentile interval of a stratified bootstrap ({ctx.reps:,} resamples)"
            + (f", drawn for {md_text(heavy)} alone (the thick line) so that {final['agent'].nunique()} agents stay "
               "readable" if heavy else "") + "."
            + (f" {md_text(pooled.note)}" if pooled.note else "") + md_text(ctx.norm.omitted()), ""]
