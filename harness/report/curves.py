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
from harness.report.bands import band_name, bandless, bandless_note, curve, few_seeds
from harness.report.builtin import ordered
from harness.report.context import Context
from harness.report.markdown import image, md_text
from harness.report.normalisation import Normalisation
from harness.report.scores import RUN_KEYS
from harness.report.style import (LEGEND_WIDTH, PUBLISHED_COLOR, TITLE_WIDTH, Entry, Style, agent_entries, figure_text,
                                  fmt_steps, legend, panels, return_axis, source_marker)


def published_points(refs: pd.DataFrame) -> pd.DataFrame:
    """One row per published number, with the agents it stands for in `agents`: the arms of one
    agent (`merge.published_for_arms`) are each held against the same numbers, drawn once."""
    keys = [c for c in refs.columns if c != "agent"]
    rows = refs.assign(key=[tuple(map(str, r)) for r in refs[keys].itertuples(index=False)])
    agents = rows.groupby("key", sort=False)["agent"].agg(lambda a: tuple(ordered(a)))
    return rows.drop_duplicates("key").assign(agents=lambda d: d["key"].map(agents)).drop(columns="key")


def point_color(agents: tuple[str, ...], style: Style) -> str:
    """A published point in the colour of the one agent it stands for; neutral where it stands for several."""
    return style.color(agents[0]) if len(agents) == 1 else PUBLISHED_COLOR


def published_panel(ax: Axes, refs: pd.DataFrame, scores: pd.DataFrame, agents: list[str], style: Style) -> None:
    """Published points beside a task's curves, one slot per step they were published at, so that
    they never crowd our last step: each point shaped by source (`source_marker`) and coloured by
    agent (`point_color`), with ± std whiskers; a short line in the agent's colour is our mean at
    that step."""
    points = published_points(refs)
    steps = sorted(points["env_steps"].unique())
    for k, step in enumerate(steps):
        at = points[points["env_steps"] == step]
        at = at.assign(rank=[agents.index(a[0]) for a in at["agents"]]).sort_values(["rank", "label"])
        for j, row in enumerate(at.itertuples()):
            x = k - 0.4 + 0.8 * (j + 0.5) / len(at)
            ax.errorbar(x, row.mean_return, yerr=row.std if np.isfinite(row.std) else None,
                        fmt=source_marker(row.label), color=point_color(row.agents, style), mfc="white",
                        ms=5, capsize=3, lw=1, zorder=3)
        ours = scores[scores["step"] == step].groupby("agent")["return"].mean()
        for agent in agents:
            if agent in ours and agent in set(refs.loc[refs["env_steps"] == step, "agent"]):
                ax.hlines(ours[agent], k - 0.45, k + 0.45, color=style.color(agent), lw=1.5, alpha=0.8)
    ax.set_xlim(-0.5, max(len(steps), 1) - 0.5)
    ax.set_xticks(range(len(steps)), [fmt_steps(s) for s in steps])
    ax.tick_params(labelleft=False)
    ax.grid(alpha=0.3, axis="y")
    ax.set_title("published", fontsize=9)
    if not steps:
        ax.text(0.5, 0.5, "none by\nthis step", transform=ax.transAxes, ha="center", va="center", fontsize=8)


def published_entries(refs: pd.DataFrame, labels: list[str], style: Style) -> list[Entry]:
    """One key entry per source: its marker in each colour its points take (`point_color`), and its
    label with the fields of its protocol that differ from ours (⚠)."""
    entries = []
    points = published_points(refs)
    for lb in labels:
        rows = points[points["label"] == lb]
        order = ordered(a[0] for a in rows["agents"])
        colors = dict.fromkeys(point_color(a, style) for a in sorted(rows["agents"], key=lambda a: order.index(a[0])))
        handle = tuple(Line2D([], [], ls="", marker=source_marker(lb), color=c, mfc="white") for c in colors)
        differs = reference.protocol_differences(rows.iloc[0], style.protocol)
        text = f"{lb}" + (f" (⚠ {', '.join(differs)})" if differs else "")
        entries.append((handle, textwrap.fill(text, LEGEND_WIDTH, subsequent_indent="  ")))
    return entries


def learning_curves_figure(scores: pd.DataFrame, refs: pd.DataFrame, style: Style, per_seed: bool,
                           norm: Normalisation) -> Figure:
    """One panel per task, one line per agent with its band, clipped to the task's bounds where its
    anchors are bounds (a DMC task's 0 to its episode length, `normalisation`); each seed's
    line where the band would rest on fewer than MIN_BAND_SEEDS seeds, or everywhere with
    `per_seed`. Beside each panel, the published points up to our furthest step (later ones stay
    in the tables), as markers with whiskers, so that their spread of seeds cannot be read as our
    band."""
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
        for agent in agents:
            g = t[t["agent"] == agent]
            if g.empty:
                continue
            c = curve(g, "return", style.band)
            few = few_seeds(c, style.band)
            if few:
                lone.append(f"{style.label(agent)} on {figure_text(task)}")
            ax.plot(c["step"], c["mean"], color=style.color(agent), lw=1.8)
            bounds = norm.anchors.get(task)
            lo, hi = (bounds.low, bounds.high) if bounds and bounds.bounded else (None, None)
            ax.fill_between(c["step"], c["lo"].clip(lo, hi), c["hi"].clip(lo, hi),
                            color=style.color(agent), alpha=0.2, lw=0)
            if per_seed or few:
                for _, s in g.groupby("seed"):
                    ax.plot(s["step"], s["return"], color=style.color(agent), lw=0.6, alpha=0.45)
        if grid.side:
            published_panel(grid.side[i], shown_refs[shown_refs["task"] == task], t, agents, style)
        return_axis(ax, style, figure_text(task), t["return"].min(), t["return"].max())
        ax.xaxis.set_major_formatter(FuncFormatter(fmt_steps))
        ax.set_xlabel("environment steps")
    points = published_entries(shown_refs, labels, style)
    ours = [(Line2D([], [], color="0.3", lw=1.5), "our mean at a published step")] if points else []
    legend(grid, [agent_entries(agents, style), ours + points])
    published = ("published (beside each panel): markers with whiskers of ± 1 std across their seeds, a spread of "
                 "seeds and not an interval of the mean; ⚠ where measured otherwise than ours")
    title = textwrap.fill(f"Evaluation return, mean over seeds; shaded: {band_name(style.band)}"
                          f"{bandless_note(sorted(lone), seeds_drawn=True)}", TITLE_WIDTH, break_on_hyphens=False)
    grid.fig.suptitle(title + (f"\n{textwrap.fill(published, TITLE_WIDTH, break_on_hyphens=False)}" if points else ""))
    return grid.fig


def section(ctx: Context) -> list[str]:
    if ctx.evals.empty:
        return ["No evaluations have been written yet.", ""]
    scores, band = ctx.scores, ctx.style.band
    partial = len(scores[RUN_KEYS].drop_duplicates()) - len(ctx.final[RUN_KEYS].drop_duplicates())
    y_range = "each panel its own y range" if ctx.style.ylim == "task" else "every return axis 0–1000"
    curves = ctx.figure(learning_curves_figure(scores, ctx.refs, ctx.style, ctx.per_seed, ctx.norm), "learning_curves")
    return ["## Learning curves", "", image(curves, "learning curves"), "",
            f"One panel per task ({y_range}); lines are the mean over seeds; shaded band: {band_name(band)}"
            + (", cut at a DMC task's bounds (0 to its episode length)"
               if band != "none" and any(a.bounded for a in ctx.norm.anchors.values()) else "")
            + bandless_note([md_text(cell) for cell in bandless(scores, band)], seeds_drawn=True)
            + ("; thin lines are single seeds" if ctx.per_seed else "")
            + ". Beside each panel, published numbers up to our last step, one column per step they were "
            "published at: open markers with whiskers of ± 1 std across the source's seeds (a spread of seeds, "
            "wider than an interval of the mean would be, so never the same kind of band as ours), shaped by "
            "source, the same in every report, and coloured by agent, or grey where one number stands for "
            "several arms of an agent (⚠ in the key where a source measured otherwise than we do), and a short "
            "line of each agent's colour for our mean at that step."
            + (f" The curves hold the evaluations so far of {partial} run{'s' if partial > 1 else ''} not done "
               "(partial: listed under Runs), which no table below holds." if partial else ""), ""]
