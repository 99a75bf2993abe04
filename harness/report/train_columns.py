"""The Training metrics section: any train.parquet column that `--plot-train` names, over steps, one
panel per task and one curve per agent with the report's band. The columns are the harness's own,
the metrics agents declare and those an agent logs of its own, `<agent>/<metric>` (docs/agents.md)."""

import pandas as pd
from matplotlib.figure import Figure

from harness.errors import UserError
from harness.report.bands import band_name, bandless_note, curve, few_seeds
from harness.report.builtin import ordered
from harness.report.context import Context
from harness.report.markdown import file_name, image, md_text
from harness.report.style import Style, agent_entries, figure_text, finish_axis, legend, panels
from harness.report.temperature import binned

IDENTIFYING = ("agent", "task", "seed", "step", "episode")  # what a row is, not what it measured


def plottable(train: pd.DataFrame) -> list[str]:
    """The columns of training rows that hold a value somewhere."""
    return [c for c in train.columns if c not in IDENTIFYING and train[c].notna().any()]


def check(train: pd.DataFrame, columns: list[str]) -> None:
    """A UserError where `--plot-train` names a column no training row has a value in, or one twice."""
    have = plottable(train)
    for column in columns:
        if column not in have:
            raise UserError(f"--plot-train: no values of {column!r} in the runs' train.parquet "
                            f"(columns with values: {', '.join(have) or 'none'})")
    twice = sorted({c for c in columns if columns.count(c) > 1})
    if twice:
        raise UserError(f"--plot-train names {', '.join(twice)} more than once")


def column_figure(train: pd.DataFrame, column: str, style: Style) -> Figure:
    """`column` of training episodes against steps per task, the mean over seeds with the report's band."""
    d = train.dropna(subset=[column])
    tasks = sorted(d["task"].unique())
    agents = ordered(d["agent"].unique())
    grid = panels(len(tasks))
    lone: set[str] = set()
    for i, task in enumerate(tasks):
        t = d[d["task"] == task]
        ax = grid.axes[0, i]
        for agent in agents:
            b = curve(binned(t[t["agent"] == agent], column), column, style.band)
            if b.empty:
                continue
            if few_seeds(b, style.band):
                lone.add(f"{style.label(agent)} on {figure_text(task)}")
            # A curve of one binned point is a point: without a marker a line of it draws nothing.
            ax.plot(b["step"], b["mean"], color=style.color(agent), lw=1.8, marker="o" if len(b) == 1 else None)
            ax.fill_between(b["step"], b["lo"], b["hi"], color=style.color(agent), alpha=0.2, lw=0)
        finish_axis(ax, figure_text(task), figure_text(column))
        ax.set_xlabel("environment steps")
    legend(grid, [agent_entries(agents, style)])
    grid.fig.suptitle(f"{figure_text(column)} over training\n(mean over seeds; band: "
                      f"{band_name(style.band)}{bandless_note(sorted(lone))})")
    return grid.fig


def section(ctx: Context) -> list[str]:
    """Nothing where `--plot-train` names no column."""
    if not ctx.plot_train:
        return []
    out = ["## Training metrics", "",
           "Columns of train.parquet, one value per training episode (a metric's mean over the episode's updates), "
           "averaged per seed in 40 bins of steps; an agent that logs no such column has no curve.", ""]
    names: set[str] = set()
    for column in ctx.plot_train:
        base = f"train_{file_name(column)}"
        name, k = base, 1
        while name in names:  # two columns whose names differ only where a file name cannot
            name, k = f"{base}-{k}", k + 1
        names.add(name)
        out += [f"### {md_text(column)}", "", image(ctx.figure(column_figure(ctx.train, column, ctx.style), name),
                                                    md_text(column)), ""]
    return out
