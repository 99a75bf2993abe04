"""The Learning curves section: each task's evaluation returns against steps, with the published
numbers beside them up to our furthest step (later ones stay in the tables)."""

import textwrap

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter

from harness import reference
from harness.report.bands import band_name, bandless, bandless_note, curve, one_seed
from harness.report.builtin import ordered
from harness.report.context import Context
from harness.report.markdown import image, md_text
from harness.report.scores import RUN_KEYS
from harness.report.style import (LEGEND_WIDTH, MARKERS, Entry, Style, agent_entries, figure_text, fmt_steps, legend,
                                  panels, return_axis)


def published_panel(ax: Axes, refs: pd.DataFrame, scores: pd.DataFrame, labels: list[str], agents: list[str],
                    style: Style) -> None:
    """Published points beside a task's curves, one slot per step they were published at, so that
    they never crowd our last step: each point coloured by agent and shaped by source, with ± std;
    a short line in the agent's colour is our mean at that step."""
    steps = sorted(refs["env_steps"].unique())
    for k, step in enumerate(steps):
        at = refs[refs["env_steps"] == step]
        at = at.assign(rank=at["agent"].map(agents.index)).sort_values(["rank", "label"])
        for j, row in enumerate(at.itertuples()):
            x = k - 0.4 + 0.8 * (j + 0.5) / len(at)
            ax.errorbar(x, row.mean_return, yerr=row.std if np.isfinite(row.std) else None,
                        fmt=MARKERS[labels.index(row.label) % len(MARKERS)], color=style.color(row.agent), mfc="white",
                        ms=5, capsize=2, lw=1, zorder=3)
        ours = scores[scores["step"] == step].groupby("agent")["return"].mean()
        for agent in agents:
            if agent in ours and agent in set(at["agent"]):
                ax.hlines(ours[agent], k - 0.45, k + 0.45, color=style.color(agent), lw=1.5, alpha=0.8)
    ax.set_xlim(-0.5, max(len(steps), 1) - 0.5)
    ax.set_xticks(range(len(steps)), [fmt_steps(s) for s in steps])
    ax.tick_params(labelleft=False)
    ax.grid(alpha=0.3, axis="y")
    ax.set_title("published", fontsize=9)
    if not steps:
        ax.text(0.5, 0.5, "none by\nthis step", transform=ax.transAxes, ha="center", va="center", fontsize=8)


def published_entries(refs: pd.DataFrame, labels: list[str], style: Style) -> list[Entry]:
    """One key entry per source: its marker in the colour of each agent it has numbers for, and its
    label with the fields of its protocol that differ from ours (⚠)."""
    entries = []
    for lb in labels:
        rows = refs[refs["label"] == lb]
        marker = MARKERS[labels.index(lb) % len(MARKERS)]
        handle = tuple(Line2D([], [], ls="", marker=marker, color=style.color(a), mfc="white")
                       for a in ordered(rows["agent"].unique()))
        differs = reference.protocol_differences(rows.iloc[0], style.protocol)
        text = f"{lb}" + (f" (⚠ {', '.join(differs)})" if differs else "")
        entries.append((handle, textwrap.fill(text, LEGEND_WIDTH, subsequent_indent="  ")))
    return entries


def learning_curves_figure(scores: pd.DataFrame, refs: pd.DataFrame, style: Style, per_seed: bool) -> Figure:
    """One panel per task, one line per agent; beside each, the published points up to our furthest
    step (later ones stay in the tables)."""
    tasks = sorted(scores["task"].unique())
    agents = ordered(scores["agent"].unique())
    shown_refs = refs[refs["agent"].isin(agents) & refs["task"].isin(tasks)]
    last = scores.groupby("task")["step"].max()
    shown_refs = shown_refs[np.array([s <= last[t] for s, t in zip(shown_refs["env_steps"], shown_refs["task"])],
                                     dtype=bool)]
    labels = sorted(shown_refs["label"].unique())
    grid = panels(len(tasks), width=5.0, side=0.25 if len(shown_refs) else 0.0)
    lone: list[str] = []
    for i, task in enumerate(tasks):
        ax, t = grid.axes[0, i], scores[scores["task"] == task]
        lo, hi = np.inf, -np.inf
        for agent in agents:
            g = t[t["agent"] == agent]
            if g.empty:
                continue
            c = curve(g, "return", style.band)
            if one_seed(c, style.band):
                lone.append(figure_text(f"{agent} on {task}"))
            ax.plot(c["step"], c["mean"], color=style.color(agent), lw=1.8)
            ax.fill_between(c["step"], c["lo"], c["hi"], color=style.color(agent), alpha=0.2, lw=0)
            lo, hi = min(lo, c["lo"].min()), max(hi, c["hi"].max())
            if per_seed:
                for _, s in g.groupby("seed"):
                    ax.plot(s["step"], s["return"], color=style.color(agent), lw=0.6, alpha=0.45)
                lo, hi = min(lo, g["return"].min()), max(hi, g["return"].max())
        if grid.side:
            published_panel(grid.side[i], shown_refs[shown_refs["task"] == task], t, labels, agents, style)
        return_axis(ax, style, figure_text(task), lo, hi)
        ax.xaxis.set_major_formatter(FuncFormatter(fmt_steps))
        ax.set_xlabel("environment steps")
    points = published_entries(shown_refs, labels, style)
    ours = [(Line2D([], [], color="0.3", lw=1.5), "our mean at a published step")] if points else []
    legend(grid, [agent_entries(agents, style), ours + points])
    grid.fig.suptitle(f"Evaluation return, mean over seeds (band: {band_name(style.band)}"
                      f"{bandless_note(sorted(lone))})"
                      + ("\npublished points: mean ± std across their seeds, ⚠ where measured otherwise than ours"
                         if points else ""))
    return grid.fig


def section(ctx: Context) -> list[str]:
    if ctx.evals.empty:
        return ["No evaluations have been written yet.", ""]
    scores, band = ctx.scores, ctx.style.band
    partial = len(scores[RUN_KEYS].drop_duplicates()) - len(ctx.final[RUN_KEYS].drop_duplicates())
    y_range = "each panel its own y range" if ctx.style.ylim == "task" else "every return axis 0–1000"
    curves = ctx.figure(learning_curves_figure(scores, ctx.refs, ctx.style, ctx.per_seed), "learning_curves")
    return ["## Learning curves", "", image(curves, "learning curves"), "",
            f"One panel per task ({y_range}); lines are the mean over seeds; band: {band_name(band)}"
            + bandless_note([md_text(cell) for cell in bandless(scores, band)])
            + ("; thin lines are single seeds" if ctx.per_seed else "")
            + ". Beside each panel, published numbers up to our last step, one column per step they were "
            "published at: open markers with ± std error bars, coloured by agent and shaped by source (⚠ in the "
            "key where a source measured otherwise than we do), and a short line of each agent's colour for "
            "our mean at that step."
            + (f" The curves hold the evaluations so far of {partial} run{'s' if partial > 1 else ''} not done "
               "(partial: listed under Runs), which no table below holds." if partial else ""), ""]
