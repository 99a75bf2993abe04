"""The SAC temperature and entropy section: α and the policy's entropy over training, against the
target entropy −dim(A) a learned α is tuned toward."""

import warnings
from collections.abc import Iterable, Mapping
from functools import cache

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

from harness.report.bands import band_name, bandless_note, curve, few_seeds
from harness.report.builtin import ordered
from harness.report.context import Context
from harness.report.markdown import image
from harness.report.style import Style, agent_entries, figure_text, finish_axis, legend, panels


def action_dims(runs: pd.DataFrame, tasks: Iterable[str]) -> dict[str, int | None]:
    """dim(A) of each task (SAC's target entropy is -dim(A)) as its runs' config.json gives it; for
    runs made before config.json kept it, that of the DeepMind Control task of that name, built by
    the harness; None, with one warning for all such tasks, where neither tells."""
    from harness.dmc import tasks as dmc_tasks

    dims, untold = {}, []
    for task in tasks:
        said = runs.loc[(runs["task"] == task) & runs["configured"], "act_dim"].dropna()
        if len(said):
            dims[task] = int(said.iloc[0])
        elif task in dmc_tasks():
            dims[task] = task_action_dim(task)
        else:
            dims[task] = None
            untold.append(task)
    if untold:
        warnings.warn(f"no action size known for {', '.join(untold)}: their runs' config.json gives none and no "
                      "DeepMind Control task has that name; the temperature figure shows no target entropy there",
                      stacklevel=2)
    return dims


@cache
def task_action_dim(task: str) -> int:
    """dim(A) of one of dm_control's own tasks, from the task itself."""
    from harness.dmc import DmcEnv

    return DmcEnv(task, 0).act_dim


def binned(train: pd.DataFrame, column: str, bins: int = 40) -> pd.DataFrame:
    """Training-episode values averaged per seed in step bins: rows (seed, step at the bin's centre, value)."""
    d = train.dropna(subset=[column])
    if d.empty:
        return pd.DataFrame(columns=["seed", "step", column])
    edges = np.linspace(0, d["step"].max(), bins + 1)
    centre = (edges[:-1] + edges[1:]) / 2
    d = d.assign(step=centre[np.clip(np.searchsorted(edges, d["step"], side="left") - 1, 0, bins - 1)])
    return d.groupby(["seed", "step"], as_index=False)[column].mean()


def temperature_figure(train: pd.DataFrame, style: Style, act_dims: Mapping[str, int | None]) -> Figure | None:
    """Alpha (log scale) and policy entropy in nats against the target -dim(A) (`act_dims` by task,
    None where unknown), for the agents that log them."""
    d = train.dropna(subset=["alpha"])
    if d.empty:
        return None
    tasks = sorted(d["task"].unique())
    agents = ordered(d["agent"].unique())
    grid = panels(len(tasks), rows=2, height=2.8)
    lone: set[str] = set()
    for i, task in enumerate(tasks):
        t = d[d["task"] == task]
        for agent in agents:
            g = t[t["agent"] == agent]
            for r, column in enumerate(("alpha", "entropy")):
                b = curve(binned(g, column), column, style.band)
                if b.empty:
                    continue
                if few_seeds(b, style.band):
                    lone.add(f"{style.label(agent)} on {figure_text(task)}")
                grid.axes[r, i].plot(b["step"], b["mean"], color=style.color(agent), lw=1.8)
                grid.axes[r, i].fill_between(b["step"], b["lo"], b["hi"], color=style.color(agent), alpha=0.2, lw=0)
        positive = t["alpha"][t["alpha"] > 0]
        if len(positive) and positive.max() > 10 * positive.min():  # log scale only across a decade or more
            grid.axes[0, i].set_yscale("log")
            powers = np.floor(np.log10(positive.max())) - np.ceil(np.log10(positive.min())) + 1
            if powers < 3:  # a label at each power of ten alone would leave one or two on the axis
                grid.axes[0, i].yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
            grid.axes[0, i].yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
            grid.axes[0, i].yaxis.set_minor_formatter(NullFormatter())
        # The target's value goes in the title, not beside its line, where it would sit on the curves.
        dim = act_dims[task]
        target = "unknown" if dim is None else f"−{dim} nats"
        finish_axis(grid.axes[0, i], f"{figure_text(task)} (target entropy {target})", r"temperature $\alpha$")
        if dim is not None:
            grid.axes[1, i].axhline(-dim, color="black", ls="--", lw=1)
        finish_axis(grid.axes[1, i], None, "policy entropy (nats)")
        grid.axes[1, i].set_xlabel("environment steps")
    target_entry = (Line2D([], [], color="black", ls="--", lw=1), "target entropy −dim(A), nats")
    legend(grid, [[*agent_entries(agents, style), target_entry]])
    grid.fig.suptitle(f"SAC temperature and policy entropy over training\n(mean over seeds; band: "
                      f"{band_name(style.band)}{bandless_note(sorted(lone))})")
    return grid.fig


def section(ctx: Context) -> list[str]:
    """Nothing where no agent logs α."""
    if ctx.evals.empty or ctx.train.empty:
        return []
    tasks_with_alpha = ctx.train.dropna(subset=["alpha"])["task"].unique()
    fig = temperature_figure(ctx.train, ctx.style, action_dims(ctx.runs, tasks_with_alpha))
    if fig is None:
        return []
    return ["## SAC temperature and entropy", "",
            image(ctx.figure(fig, "temperature_entropy"), "alpha and entropy"), "",
            "From training episodes; entropy in nats. A learned α is tuned toward the target entropy "
            "−dim(A) (dashed)" + ("; `sac-fixed` and its variants keep α fixed and are shown for contrast"
                                  if (ctx.runs["base_agent"] == "sac-fixed").any() else "") + ".", ""]
