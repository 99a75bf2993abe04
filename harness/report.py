"""`harness report`: tables, figures and a report.md for one suite's results, finished or not.

A seed's score at a step is the mean of its evaluation episodes there; every statistic is then
across seeds (and, for aggregates, across tasks on return / 1000, since DMC returns lie in
[0, 1000]). Budgets are read at the last evaluation at or before the budget, from seeds whose
runs got that far; "final" is each (agent, task)'s furthest evaluation.

    <out>/report.md  <out>/figures/*.png|svg  <out>/tables/*.csv
"""

import json
import warnings
import zlib
from collections.abc import Iterable
from datetime import datetime, timezone
from functools import cache
from pathlib import Path

import numpy as np
import scipy.stats
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter, NullFormatter

from harness import reference, runstate, stats, store
from harness.errors import UserError

BUDGETS = {"100k": 100_000, "500k": 500_000, "1M": 1_000_000}
AGENT_ORDER = ("sac", "sac-fixed", "td3", "ddpg")
COLORS = {"sac": "tab:blue", "sac-fixed": "tab:purple", "td3": "tab:orange", "ddpg": "tab:green"}
EXTRA_COLORS = ("tab:red", "tab:brown", "tab:pink", "tab:olive", "tab:gray")
MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")
RUN_KEYS = ["agent", "task", "seed"]
CELL_KEYS = ["agent", "task"]


def rng_for(seed: int, purpose: str) -> np.random.Generator:
    """An independent generator per computation, so one option (e.g. --band) never shifts another's draws."""
    return np.random.default_rng([seed, zlib.crc32(purpose.encode())])


def ordered(agents: Iterable[str]) -> list[str]:
    names = set(agents)
    return [a for a in AGENT_ORDER if a in names] + sorted(names - set(AGENT_ORDER))


def color(agent: str) -> str:
    """A fixed colour per agent, the same in every figure (agents we do not know get a stable spare)."""
    return COLORS.get(agent) or EXTRA_COLORS[zlib.crc32(agent.encode()) % len(EXTRA_COLORS)]


def fmt_steps(x: float, _pos: object = None) -> str:
    if abs(x) >= 1e6:
        return f"{x / 1e6:g}M"
    if abs(x) >= 1e3:
        return f"{x / 1e3:g}k"
    return f"{x:g}"


def fmt(x: float, digits: int = 1) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


# ---------------------------------------------------------------- data


def read_runs(directory: Path) -> pd.DataFrame:
    """One row per run folder: state, step and reason from status.json, planned steps from config.json."""
    rows = []
    for run in store.run_dirs(directory):
        agent, task, seed = store.run_id(run)
        st = runstate.read(run)
        try:
            meta = store.read_config(run) or {}
        except UserError as e:
            warnings.warn(f"{e}; the run is shown without its configuration", stacklevel=2)
            meta = {}
        cfg = meta.get("config", {})
        # Runs written before config.json kept its `starts` know only their latest commit.
        starts = meta.get("starts") or [{"git_commit": meta.get("git_commit"), "machine": {}}]
        rows.append({"agent": agent, "task": task, "seed": int(seed), "state": st.get("state", "unknown"),
                     "step": int(st.get("step", 0)), "planned_steps": cfg.get("steps"),
                     "reason": st.get("reason", ""), "precision": cfg.get("precision", ""),
                     "device": meta.get("device", ""), "base_agent": meta.get("base_agent", agent),
                     "config_hash": meta.get("config_hash"),
                     "overrides": json.dumps(meta.get("overrides", {}), sort_keys=True),
                     # Runs written before config.json kept `group_seeds` count as one group per cell.
                     "group": ",".join(map(str, meta.get("group_seeds", []))),
                     "commits": " ".join(dict.fromkeys(str(s.get("git_commit") or "?")[:8] for s in starts)),
                     "cpus": "; ".join(dict.fromkeys(str((s.get("machine") or {}).get("cpu", "?")) for s in starts))})
    return pd.DataFrame(rows)


def seed_scores(evals: pd.DataFrame) -> pd.DataFrame:
    """Per (agent, task, seed, step): the mean over evaluation episodes of return, discounted return, Q(s0)."""
    cols = ["return", "discounted_return", "q_initial"]
    out = evals.groupby(RUN_KEYS + ["step"], as_index=False)[cols].mean()
    return out.sort_values(RUN_KEYS + ["step"]).reset_index(drop=True)


def at_final(scores: pd.DataFrame) -> pd.DataFrame:
    """Seeds' scores at each (agent, task)'s furthest evaluated step (seeds short of it are left out)."""
    last = scores.groupby(CELL_KEYS)["step"].transform("max")
    return scores[scores["step"] == last]


def at_budget(scores: pd.DataFrame, budget: int) -> pd.DataFrame:
    """Seeds' scores at the last evaluation at or before `budget`, for seeds whose runs reached it."""
    reached = scores.groupby(RUN_KEYS)["step"].transform("max") >= budget
    sub = scores[reached & (scores["step"] <= budget)]
    return sub.loc[sub.groupby(RUN_KEYS)["step"].idxmax()] if len(sub) else sub


def snapshots(scores: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """'final' and every standard budget that at least one seed reached, leaving out a budget whose
    rows are exactly the final ones (at 100k, "100k" is "final": one table, one set of CIs)."""
    final = at_final(scores)
    out = {"final": final}
    for label, budget in BUDGETS.items():
        vals = at_budget(scores, budget)
        same = len(vals) == len(final) and vals.sort_values(RUN_KEYS).reset_index(drop=True).equals(
            final.sort_values(RUN_KEYS).reset_index(drop=True))
        if len(vals) and not same:
            out[label] = vals
    return out


def summarize(values: pd.DataFrame) -> pd.DataFrame:
    """Per (agent, task): n seeds, mean, std (ddof=1), median and IQM of the seeds' returns."""
    rows = []
    for (agent, task), g in values.groupby(CELL_KEYS):
        x = g["return"].to_numpy()
        rows.append({"agent": agent, "task": task, "step": int(g["step"].max()), "n_seeds": len(x),
                     "mean": float(np.mean(x)), "std": float(np.std(x, ddof=1)) if len(x) > 1 else np.nan,
                     "median": float(np.median(x)), "iqm": float(stats.iqm(x))})
    return pd.DataFrame(rows)


def published_at(refs: pd.DataFrame, ours: pd.Series, sep: str) -> str:
    """Published means for this cell's agent and task at exactly its step, joined:
    'label: mean ± std (n=k), z +1.2', with z our mean's difference over the combined standard error."""
    hit = refs[(refs["agent"] == ours["agent"]) & (refs["task"] == ours["task"]) & (refs["env_steps"] == ours["step"])]
    parts = []
    for r in hit.itertuples():
        spread = f" ± {r.std:.1f}" if np.isfinite(r.std) else ""
        z = stats.welch_z(ours["mean"], ours["std"], ours["n_seeds"], r.mean_return, r.std, r.n_seeds)
        z_text = f", z {z:+.1f}" if np.isfinite(z) else ""
        parts.append(f"{r.label}: {r.mean_return:.1f}{spread} (n={r.n_seeds}){z_text}")
    return sep.join(parts)


def performance_table(scores: pd.DataFrame, runs: pd.DataFrame, refs: pd.DataFrame) -> pd.DataFrame:
    """Long table, one row per (budget, agent, task), with the published numbers at the same step."""
    planned = runs.groupby(CELL_KEYS)["planned_steps"].max()
    parts = []
    for label, vals in snapshots(scores).items():
        s = summarize(vals)
        if label != "final":
            s["step"] = BUDGETS[label]
        s.insert(0, "budget", label)
        s["planned_steps"] = pd.array([planned.get((a, t)) for a, t in zip(s["agent"], s["task"])], dtype="Int64")
        s["published"] = [published_at(refs, row, "; ") for _, row in s.iterrows()]
        parts.append(s)
    out = pd.concat(parts, ignore_index=True)
    budget_rank = {b: i for i, b in enumerate(["final", *BUDGETS])}
    agent_rank = {a: i for i, a in enumerate(ordered(out["agent"]))}
    out = out.assign(_b=out["budget"].map(budget_rank), _a=out["agent"].map(agent_rank))
    return out.sort_values(["_b", "_a", "task"]).drop(columns=["_b", "_a"]).reset_index(drop=True)


def task_scores(values: pd.DataFrame, agent: str) -> dict[str, np.ndarray]:
    """One agent's run scores per task, normalized to return / 1000."""
    d = values[values["agent"] == agent]
    return {t: g["return"].to_numpy() / 1000.0 for t, g in d.groupby("task")}


def aggregate_table(scores: pd.DataFrame, seed: int, reps: int) -> pd.DataFrame:
    """IQM, mean, median, optimality gap over tasks with stratified bootstrap 95% CIs, per budget and agent.

    An agent is aggregated at a budget only if every task it has data on reached that budget, so
    that a budget's numbers never silently average over fewer tasks than 'final'."""
    all_tasks = {a: set(scores.loc[scores["agent"] == a, "task"]) for a in scores["agent"].unique()}
    rows = []
    for label, vals in snapshots(scores).items():
        for agent in ordered(vals["agent"].unique()):
            per_task = task_scores(vals, agent)
            if set(per_task) != all_tasks[agent]:
                continue
            arrays = [per_task[t] for t in sorted(per_task)]
            for metric, fn in stats.AGGREGATES.items():
                point, lo, hi = stats.stratified_ci(arrays, fn, rng_for(seed, f"agg/{label}/{agent}/{metric}"), reps)
                rows.append({"budget": label, "agent": agent, "metric": metric, "value": point, "ci_low": lo,
                             "ci_high": hi, "n_tasks": len(arrays), "n_runs": sum(len(a) for a in arrays)})
    return pd.DataFrame(rows, columns=["budget", "agent", "metric", "value", "ci_low", "ci_high", "n_tasks", "n_runs"])


def improvement_table(scores: pd.DataFrame, seed: int, reps: int, base: str = "sac") -> pd.DataFrame:
    """P(base > other) over the tasks both have data on at each budget, with stratified bootstrap CIs."""
    cols = ["budget", "agent", "other", "probability", "ci_low", "ci_high", "n_tasks"]
    rows = []
    for label, vals in snapshots(scores).items():
        mine = task_scores(vals, base)
        for other in ordered(vals["agent"].unique()):
            if other == base:
                continue
            theirs = task_scores(vals, other)
            tasks = sorted(set(mine) & set(theirs))
            if not tasks:
                continue
            p, lo, hi = stats.probability_of_improvement_ci(
                [mine[t] for t in tasks], [theirs[t] for t in tasks], rng_for(seed, f"poi/{label}/{other}"), reps)
            rows.append({"budget": label, "agent": base, "other": other, "probability": p, "ci_low": lo,
                         "ci_high": hi, "n_tasks": len(tasks)})
    return pd.DataFrame(rows, columns=cols)


BANDS = {
    "ci": "95% Student-t CI of the mean across seeds",
    "std": "± 1 std across seeds",
    "minmax": "min to max across seeds",
    "none": "no band",
}


def band_name(band: str) -> str:
    return BANDS[band]


def curve(g: pd.DataFrame, column: str, band: str) -> pd.DataFrame:
    """Mean across seeds per step, with the report's band around it (`BANDS`).

    'ci' is a Student-t interval, mean ± t(0.975, n-1)·s/√n: with 5 seeds a percentile bootstrap of
    the mean undercovers (it cannot be wider than the seeds' own spread allows), t does not."""
    rows = []
    for step, s in g.groupby("step"):
        x = s[column].dropna().to_numpy()
        if len(x) == 0:
            continue
        m = float(np.mean(x))
        if band == "std" and len(x) > 1:
            sd = float(np.std(x, ddof=1))
            lo, hi = m - sd, m + sd
        elif band == "ci" and len(x) > 1:
            half = float(scipy.stats.t.ppf(0.975, len(x) - 1) * np.std(x, ddof=1) / np.sqrt(len(x)))
            lo, hi = m - half, m + half
        elif band == "minmax":
            lo, hi = float(np.min(x)), float(np.max(x))
        else:
            lo, hi = m, m
        rows.append({"step": step, "mean": m, "lo": lo, "hi": hi, "n": len(x)})
    return pd.DataFrame(rows, columns=["step", "mean", "lo", "hi", "n"])


def iqm_curve(scores: pd.DataFrame, agent: str, seed: int, reps: int) -> pd.DataFrame:
    """IQM over tasks and seeds of return / 1000 at each step every one of the agent's tasks was evaluated at."""
    d = scores[scores["agent"] == agent]
    steps = set.intersection(*(set(g["step"]) for _, g in d.groupby("task")))
    rows = []
    for step in sorted(steps):
        at = d[d["step"] == step]
        arrays = [g["return"].to_numpy() / 1000.0 for _, g in at.groupby("task")]
        point, lo, hi = stats.stratified_ci(arrays, stats.aggregate_iqm, rng_for(seed, f"iqm/{agent}/{step}"), reps)
        rows.append({"step": step, "iqm": point, "lo": lo, "hi": hi})
    return pd.DataFrame(rows)


@cache
def action_dim(task: str) -> int:
    """dim(A) of a DMC task (not stored with results); SAC's target entropy is -dim(A)."""
    from harness.env import Env

    return Env(task, 0).act_dim


def binned(train: pd.DataFrame, column: str, bins: int = 40) -> pd.DataFrame:
    """Training-episode values averaged per seed in step bins: rows (seed, step at the bin's centre, value)."""
    d = train.dropna(subset=[column])
    if d.empty:
        return pd.DataFrame(columns=["seed", "step", column])
    edges = np.linspace(0, d["step"].max(), bins + 1)
    centre = (edges[:-1] + edges[1:]) / 2
    d = d.assign(step=centre[np.clip(np.searchsorted(edges, d["step"], side="left") - 1, 0, bins - 1)])
    return d.groupby(["seed", "step"], as_index=False)[column].mean()


# ---------------------------------------------------------------- figures


def panels(n: int, width: float = 4.2, height: float = 3.2, rows: int = 1) -> tuple[Figure, np.ndarray]:
    """`n` panels laid out 3 across, each a stack of `rows` axes (e.g. alpha above entropy): axes[rows, n]."""
    ncols = min(n, 3)
    nblocks = -(-n // ncols)
    fig = Figure(figsize=(width * ncols, height * nblocks * rows + 0.9), layout="constrained")
    grid = fig.subplots(nblocks * rows, ncols, squeeze=False)
    axes = np.empty((rows, n), dtype=object)
    for i in range(n):
        for r in range(rows):
            axes[r, i] = grid[(i // ncols) * rows + r, i % ncols]
    for i in range(n, nblocks * ncols):
        for r in range(rows):
            grid[(i // ncols) * rows + r, i % ncols].set_visible(False)
    return fig, axes


def finish_axis(ax: Axes, title: str | None = None, ylabel: str | None = None) -> None:
    ax.xaxis.set_major_formatter(FuncFormatter(fmt_steps))
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title)
    if ylabel:
        ax.set_ylabel(ylabel)


def save(fig: Figure, figures: Path, name: str) -> str:
    """Write name.png and name.svg; returns the PNG path relative to the report."""
    figures.mkdir(parents=True, exist_ok=True)
    fig.savefig(figures / f"{name}.png", dpi=110)
    fig.savefig(figures / f"{name}.svg")
    return f"figures/{name}.png"


def legend(fig: Figure, groups: list[list], ncols: int) -> None:
    """One legend below the panels; each group of handles starts a new row, read left to right.

    Columns are capped by the figure's width so that long labels are never cut off at its edges."""
    longest = max(len(h.get_label()) for group in groups for h in group)
    ncols = max(1, min(ncols, int(fig.get_figwidth() / (0.8 + 0.075 * longest))))
    rows: list[list] = []
    for group in groups:
        rows += [group[i:i + ncols] for i in range(0, len(group), ncols)]
    blank = Line2D([], [], alpha=0.0, label=" ")
    grid = [row + [blank] * (ncols - len(row)) for row in rows]
    handles = [grid[r][c] for c in range(ncols) for r in range(len(grid))]  # matplotlib fills columns first
    fig.legend(handles=handles, loc="outside lower center", ncols=ncols, frameon=False, fontsize=9)


def learning_curves_figure(scores: pd.DataFrame, refs: pd.DataFrame, band: str, per_seed: bool,
                           figures: Path) -> str:
    """One panel per task, one line per agent, published points with error bars at their steps."""
    tasks = sorted(scores["task"].unique())
    agents = ordered(scores["agent"].unique())
    fig, axes = panels(len(tasks))
    shown_refs = refs[refs["agent"].isin(agents) & refs["task"].isin(tasks)]
    labels = sorted(shown_refs["label"].unique())
    used_labels: set[str] = set()
    for ax, task in zip(axes[0], tasks):
        t = scores[scores["task"] == task]
        xmax = float(t["step"].max())
        for agent in agents:
            g = t[t["agent"] == agent]
            if g.empty:
                continue
            c = curve(g, "return", band)
            ax.plot(c["step"], c["mean"], color=color(agent), lw=1.8)
            ax.fill_between(c["step"], c["lo"], c["hi"], color=color(agent), alpha=0.2, lw=0)
            if per_seed:
                for _, s in g.groupby("seed"):
                    ax.plot(s["step"], s["return"], color=color(agent), lw=0.6, alpha=0.45)
        # Published points up to our furthest step (later ones would squash our curves); they are
        # nudged sideways by source so that points at the same step stay readable.
        r = shown_refs[(shown_refs["task"] == task) & (shown_refs["env_steps"] <= xmax * 1.02)]
        for row in r.itertuples():
            j = labels.index(row.label)
            dx = 0.012 * xmax * (j - (len(labels) - 1) / 2)
            ax.errorbar(row.env_steps + dx, row.mean_return, yerr=row.std if np.isfinite(row.std) else None,
                        fmt=MARKERS[j % len(MARKERS)], color=color(row.agent), mfc="white", ms=5, capsize=2,
                        lw=1, zorder=3)
            used_labels.add(row.label)
        top = ax.get_ylim()[1]
        ax.set_ylim(bottom=-0.04 * top)  # returns are >= 0; cut published error bars that reach below
        finish_axis(ax, task, "eval return")
        ax.set_xlabel("environment steps")
    lines = [Line2D([], [], color=color(a), lw=2, label=a) for a in agents]
    points = [Line2D([], [], ls="", marker=MARKERS[labels.index(lb) % len(MARKERS)], color="0.3", mfc="white",
                     label=f"published: {lb}") for lb in labels if lb in used_labels]
    legend(fig, [lines, points], max(len(lines), min(len(points), 4)))
    fig.suptitle(f"Evaluation return, mean over seeds\n(band: {band_name(band)})")
    return save(fig, figures, "learning_curves")


def sample_efficiency_figure(scores: pd.DataFrame, seed: int, reps: int, figures: Path) -> str:
    """IQM across tasks against steps: how fast each agent gets good, not only where it ends."""
    fig = Figure(figsize=(6.4, 4.4), layout="constrained")
    ax = fig.subplots()
    agents = ordered(scores["agent"].unique())
    for agent in agents:
        c = iqm_curve(scores, agent, seed, reps)
        ax.plot(c["step"], c["iqm"], color=color(agent), lw=1.8, label=agent)
        ax.fill_between(c["step"], c["lo"], c["hi"], color=color(agent), alpha=0.2, lw=0)
    finish_axis(ax, "IQM across tasks and seeds (95% stratified bootstrap CI)", "IQM of return / 1000")
    ax.set_xlabel("environment steps")
    ax.legend(frameon=False)
    return save(fig, figures, "sample_efficiency")


def profile_figure(values: pd.DataFrame, seed: int, reps: int, figures: Path) -> str:
    """The whole distribution of final scores, which a single aggregate number hides."""
    taus = np.linspace(0.0, 1.0, 101)
    fig = Figure(figsize=(6.4, 4.4), layout="constrained")
    ax = fig.subplots()
    for agent in ordered(values["agent"].unique()):
        per_task = task_scores(values, agent)
        point, lo, hi = stats.performance_profile([per_task[t] for t in sorted(per_task)], taus,
                                                  rng_for(seed, f"profile/{agent}"), reps)
        ax.plot(taus, point, color=color(agent), lw=1.8, label=f"{agent} ({len(per_task)} tasks)")
        ax.fill_between(taus, lo, hi, color=color(agent), alpha=0.2, lw=0)
    ax.set_xlabel(r"normalized score $\tau$ (return / 1000)")
    ax.set_ylabel(r"fraction of runs with score > $\tau$")
    ax.set_title("Performance profile at the final evaluation (95% CI)")
    ax.set_xlim(0, 1)
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(frameon=False)
    return save(fig, figures, "performance_profile")


def temperature_figure(train: pd.DataFrame, band: str, figures: Path) -> str | None:
    """Alpha (log scale) and policy entropy against -dim(A), for the agents that log them (SAC's)."""
    d = train.dropna(subset=["alpha"])
    if d.empty:
        return None
    tasks = sorted(d["task"].unique())
    agents = ordered(d["agent"].unique())
    fig, axes = panels(len(tasks), rows=2, height=2.8)
    for i, task in enumerate(tasks):
        t = d[d["task"] == task]
        for agent in agents:
            g = t[t["agent"] == agent]
            for r, column in enumerate(("alpha", "entropy")):
                b = curve(binned(g, column), column, band)
                if b.empty:
                    continue
                axes[r, i].plot(b["step"], b["mean"], color=color(agent), lw=1.8)
                axes[r, i].fill_between(b["step"], b["lo"], b["hi"], color=color(agent), alpha=0.2, lw=0)
        positive = t["alpha"][t["alpha"] > 0]
        if len(positive) and positive.max() > 10 * positive.min():  # log scale only across a decade or more
            axes[0, i].set_yscale("log")
            axes[0, i].yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
            axes[0, i].yaxis.set_minor_formatter(NullFormatter())
        finish_axis(axes[0, i], task, r"temperature $\alpha$")
        target = -action_dim(task)
        axes[1, i].axhline(target, color="black", ls="--", lw=1)
        axes[1, i].annotate(f"target −dim(A) = {target}", (0.02, target), xycoords=("axes fraction", "data"),
                            textcoords="offset points", xytext=(0, 4), fontsize=8)
        finish_axis(axes[1, i], None, "policy entropy (nats)")
        axes[1, i].set_xlabel("environment steps")
    handles = [Line2D([], [], color=color(a), lw=2, label=a) for a in agents]
    handles.append(Line2D([], [], color="black", ls="--", lw=1, label="target entropy −dim(A)"))
    legend(fig, [handles], len(handles))
    fig.suptitle(f"SAC temperature and policy entropy over training\n(mean over seeds; band: {band_name(band)})")
    return save(fig, figures, "temperature_entropy")


def soft_critics(runs: pd.DataFrame) -> set[str]:
    """The agents whose critic learns a soft value (SAC's, and variants of it): they are compared
    with soft returns, never with plain ones. An agent whose code is not here is taken as plain."""
    from harness import registry

    soft = set()
    for agent, base in runs[["agent", "base_agent"]].drop_duplicates().itertuples(index=False):
        try:
            if registry.lookup(base).cls.soft_value:
                soft.add(agent)
        except UserError as e:
            warnings.warn(f"{e}; its critic is compared with the plain discounted return", stacklevel=2)
    return soft


def overestimation_figure(scores: pd.DataFrame, values: pd.DataFrame, soft_agents: set[str], band: str,
                          figures: Path) -> str | None:
    """Each critic against the return it is trained to predict, on the policy it evaluates (as in the
    TD3 paper's Figure 1): a soft critic's Q(s0, a0 ~ pi) against the Monte Carlo soft return of the
    stochastic policy (values.parquet), a plain critic's Q(s0, pi(s0)) against the discounted return
    of the deterministic policy (evals.parquet). Soft and plain values are on separate rows."""
    soft = values.groupby(RUN_KEYS + ["step"], as_index=False)[["q_initial", "soft_return"]].mean()
    plain = scores[~scores["agent"].isin(soft_agents)]
    rows = [(d, target, label) for d, target, label in (
        (soft, "soft_return", "soft value from $s_0$"), (plain, "discounted_return", "discounted return from $s_0$"))
        if not d.empty]
    if not rows:
        return None
    tasks = sorted(set(scores["task"]) | set(soft["task"]))
    fig, axes = panels(len(tasks), rows=len(rows))
    agents = []
    for r, (data, target, label) in enumerate(rows):
        for i, task in enumerate(tasks):
            ax, t = axes[r, i], data[data["task"] == task]
            for agent in ordered(t["agent"].unique()):
                agents.append(agent)
                g = t[t["agent"] == agent]
                for column, ls in (("q_initial", "-"), (target, "--")):
                    c = curve(g, column, band)
                    ax.plot(c["step"], c["mean"], color=color(agent), lw=1.6, ls=ls)
                    ax.fill_between(c["step"], c["lo"], c["hi"], color=color(agent), alpha=0.12, lw=0)
            finish_axis(ax, task if r == 0 else None, label)
            ax.set_xlabel("environment steps")
    lines = [Line2D([], [], color=color(a), lw=2, label=a) for a in ordered(set(agents))]
    styles = [Line2D([], [], color="0.3", lw=1.6, label="critic's Q at the first state"),
              Line2D([], [], color="0.3", lw=1.6, ls="--", label="return it predicts, measured")]
    legend(fig, [lines, styles], len(lines))
    fig.suptitle(f"Critic estimate vs the return it is trained to predict\n(mean over seeds; band: {band_name(band)})")
    return save(fig, figures, "overestimation")


def sweeps(runs: pd.DataFrame) -> dict[tuple[str, str], dict[str, float]]:
    """The sweeps a report holds: (base agent, key) -> {agent: value} for the variants of one base
    that each set that one numeric key, where there are at least two of them."""
    found: dict[tuple[str, str], dict[str, float]] = {}
    for agent, base, overrides in runs[["agent", "base_agent", "overrides"]].drop_duplicates().itertuples(index=False):
        settings = json.loads(overrides)
        if len(settings) == 1:
            (key, value), = settings.items()
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                found.setdefault((base, key), {})[agent] = float(value)
    return {k: v for k, v in found.items() if len(v) > 1}


LAST_EVALS = 3  # the sensitivity figure's second measure: the mean over each seed's last evaluations


def sensitivity(scores: pd.DataFrame, train: pd.DataFrame, members: dict[str, float], key: str, band: str,
                figures: Path) -> tuple[str, pd.DataFrame]:
    """Final return (and the mean over the last LAST_EVALS evaluations) against the swept value, per
    task; for an alpha sweep, learned-alpha `sac` as a horizontal band and its final alpha marked."""
    d = scores[scores["agent"].isin(members)].assign(value=lambda x: x["agent"].map(members))
    tasks = sorted(d["task"].unique())
    fig, axes = panels(len(tasks))
    rows = []
    for ax, task in zip(axes[0], tasks):
        t = d[d["task"] == task]
        final = at_final(t)
        recent = t[t.groupby(RUN_KEYS)["step"].rank(ascending=False, method="first") <= LAST_EVALS]
        recent = recent.groupby(RUN_KEYS + ["value"], as_index=False)["return"].mean()
        for data, ls, label in ((final, "-", "final evaluation"), (recent, "--", f"mean of last {LAST_EVALS}")):
            c = curve(data.rename(columns={"step": "at", "value": "step"}), "return", band)
            ax.plot(c["step"], c["mean"], color="0.2", ls=ls, marker="o", ms=4, label=label)
            ax.fill_between(c["step"], c["lo"], c["hi"], color="0.2", alpha=0.12, lw=0)
            rows += [{"task": task, key: r.step, "measure": label, "n_seeds": r.n, "mean": r.mean, "lo": r.lo,
                      "hi": r.hi} for r in c.itertuples()]
        learned = scores[(scores["agent"] == "sac") & (scores["task"] == task)] if key == "alpha" else scores[:0]
        if len(learned):
            c = curve(at_final(learned).assign(step=0), "return", band).iloc[0]
            ax.axhspan(c["lo"], c["hi"], color=color("sac"), alpha=0.15, lw=0)
            ax.axhline(c["mean"], color=color("sac"), lw=1.5, label="learned α (sac), final")
            ends = train[(train["agent"] == "sac") & (train["task"] == task)].dropna(subset=["alpha"])
            if len(ends):
                alpha = float(ends.loc[ends.groupby("seed")["step"].idxmax(), "alpha"].mean())
                ax.axvline(alpha, color=color("sac"), ls=":", lw=1.5, label=f"where learned α ends ({alpha:.3g})")
        if (d["value"] > 0).all():
            ax.set_xscale("log")
        ax.set_title(task)
        ax.set_xlabel(key)
        ax.set_ylabel("evaluation return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"Sensitivity to {key}\n(mean over seeds; band: {band_name(band)})")
    return save(fig, figures, f"sensitivity_{key}"), pd.DataFrame(rows)


# ---------------------------------------------------------------- markdown


def md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def image(path: str, alt: str) -> str:
    return f"![{alt}]({path}) ([SVG]({path.removesuffix('.png')}.svg))"


def runs_section(runs: pd.DataFrame) -> list[str]:
    counts = runs["state"].value_counts()
    summary = ", ".join(f"{counts[s]} {s}" for s in runstate.STATES if s in counts)
    tasks = sorted(runs["task"].unique())
    rows = []
    for agent in ordered(runs["agent"].unique()):
        row = [agent]
        for task in tasks:
            c = runs[(runs["agent"] == agent) & (runs["task"] == task)]["state"].value_counts()
            row.append(", ".join(f"{c[s]} {s}" for s in runstate.STATES if s in c) or "-")
        rows.append(row)
    plural = "" if len(runs) == 1 else "s"
    out = ["## Runs", "", f"{len(runs)} run{plural}: {summary}. Seeds per cell and their state:", "",
           md_table(["agent", *tasks], rows), ""]
    unfinished = runs[runs["state"] != "done"]
    if len(unfinished):
        out += ["Runs not done (their evaluations so far are included; tables say how many seeds each cell holds):",
                "", md_table(["agent", "task", "seed", "state", "step", "reason"],
                             [[r.agent, r.task, r.seed, r.state,
                               f"{r.step:,} / {int(r.planned_steps):,}" if pd.notna(r.planned_steps) else f"{r.step:,}",
                               (r.reason or "").replace("|", "/")[:120]]
                              for r in unfinished.itertuples()]), ""]
    else:
        out += ["All runs are done.", ""]
    return out


def performance_section(perf: pd.DataFrame) -> list[str]:
    out = ["## Final performance", "",
           "Evaluation return across seeds: mean ± std (ddof 1), median and IQM. `seeds` is the number of seeds "
           "in the cell. Published numbers are at the same environment step (mean ± std across their seeds); "
           "z is our mean minus theirs over the combined standard error √(s₁²/n₁ + s₂²/n₂), shown where both "
           "sides have a std and at least 2 seeds; with so few seeds it is a rough guide, not a significance test.",
           ""]
    for label, g in perf.groupby("budget", sort=False):
        title = "At each cell's final evaluation" if label == "final" else f"At {label} steps"
        rows = []
        for r in g.itertuples():
            step = f"{r.step:,}" + (f" / {int(r.planned_steps):,}" if label == "final" and pd.notna(r.planned_steps)
                                    else "")
            mean_std = fmt(r.mean) + (f" ± {fmt(r.std)}" if np.isfinite(r.std) else "")
            rows.append([r.agent, r.task, r.n_seeds, step, mean_std, fmt(r.median), fmt(r.iqm),
                         r.published.replace("; ", "<br>") or "-"])
        step_col = "step / planned" if label == "final" else "step"
        out += [f"### {title}", "", md_table(["agent", "task", "seeds", step_col, "mean ± std", "median", "IQM",
                                              "published"], rows), ""]
    return out


def aggregates_section(agg: pd.DataFrame, poi: pd.DataFrame) -> list[str]:
    out = ["## Aggregates across tasks", "",
           "On return / 1000, all runs of all tasks pooled; 95% CIs from a stratified bootstrap (seeds resampled "
           "within each task). Optimality gap: mean of max(0, 1 − score), lower is better. A budget row appears "
           "only where every task of that agent reached the budget.", ""]
    metrics = list(stats.AGGREGATES)
    for label, g in agg.groupby("budget", sort=False):
        rows = []
        for agent, a in g.groupby("agent", sort=False):
            by = a.set_index("metric")
            rows.append([agent, *(f"{by.at[m, 'value']:.3f} [{by.at[m, 'ci_low']:.3f}, {by.at[m, 'ci_high']:.3f}]"
                                  for m in metrics), int(a["n_tasks"].iloc[0]), int(a["n_runs"].iloc[0])])
        title = "At the final evaluation" if label == "final" else f"At {label} steps"
        out += [f"### {title}", "",
                md_table(["agent", *metrics, "tasks", "runs"], rows), ""]
    if len(poi):
        out += ["### Probability of improvement", "",
                "P(a run of `sac` scores higher than a run of the other agent), averaged over the tasks both have "
                "(ties count ½); above 0.5 favours `sac`.", "",
                md_table(["budget", "sac vs", "P(sac > other)", "95% CI", "tasks"],
                         [[r.budget, r.other, f"{r.probability:.3f}", f"[{r.ci_low:.3f}, {r.ci_high:.3f}]", r.n_tasks]
                          for r in poi.itertuples()]), ""]
    return out


def compute_section(runs: pd.DataFrame, evals: pd.DataFrame) -> list[str]:
    """Wall time and throughput per run group, from the evaluations' cumulative wall clock."""
    wall = evals.groupby(["agent", "task", "seed"])["wall_time_s"].max().rename("wall").reset_index()
    cells = runs.merge(wall, on=["agent", "task", "seed"])
    rows, total = [], 0.0
    groups, order = cells.groupby(["agent", "task"]), ordered(cells["agent"])
    for agent, task in sorted(groups.groups, key=lambda key: (order.index(key[0]), key[1])):
        g = groups.get_group((agent, task))
        # Seeds that train together take their slowest seed's time; a cell's seeds may have been
        # trained as several groups one after another (`--seed-list`), whose times add up.
        hours = g.groupby("group")["wall"].max().sum() / 3600
        total += hours
        steps_per_s = g["step"].sum() / (hours * 3600) if hours > 0 else np.nan
        rows.append([agent, task, len(g), f"{g['step'].min():,}", fmt(hours, 2), fmt(steps_per_s, 0),
                     " ".join(sorted(set(g["precision"]))), " ".join(dict.fromkeys(" ".join(g["commits"]).split())),
                     "; ".join(sorted(set(g["cpus"])))])
    return ["## Compute", "",
            f"Wall time of each cell (its seeds train together, or as several groups whose times add up), "
            f"training and evaluation included, summed over the stretches of a resumed run: {total:.1f} h in all. "
            "Steps/s counts every seed's environment steps. Commits and CPUs list every start of the group's runs.", "",
            md_table(["agent", "task", "seeds", "step", "hours", "steps/s", "precision", "commits", "CPU"], rows), ""]


def credits_section() -> list[str]:
    lic = reference.licenses()
    rows = [[r.label, r.source, r.license] for r in lic.itertuples()]
    return ["## Published references", "",
            "From `harness/data/published_returns.csv` (see `harness/data/README.md`). Step counting and "
            "protocols differ between sources; read each row's `note` before comparing. Points beyond our last "
            "evaluated step are left off the figures but stay in the tables.", "",
            md_table(["label", "source", "licence"], rows), ""]


def merge(directories: list[Path]) -> tuple[pd.DataFrame, dict[str, pd.DataFrame]]:
    """Runs and their rows (evals, train, values) from several results folders, as one.

    The same run (agent, task, seed) in two folders is refused where their configurations differ,
    with the difference, as `run` refuses it; where they agree, the first folder's copy is kept."""
    from harness.scheduler import config_diff

    seen: dict[tuple, tuple[Path, str | None]] = {}  # run id -> (the folder it was first in, its hash)
    runs, rows = [], {kind: [] for kind in store.SCHEMAS}
    for directory in directories:
        folder = read_runs(directory)
        fresh = []
        for agent, task, seed, config_hash in folder[[*RUN_KEYS, "config_hash"]].itertuples(index=False):
            key = (agent, task, seed)
            fresh.append(key not in seen)
            if key not in seen:
                seen[key] = (directory, config_hash)
                continue
            first, first_hash = seen[key]
            first_run, run = (Path(d) / "runs" / f"agent={agent}" / f"task={task}" / f"seed={seed}" for d in (first, directory))
            if first_hash != config_hash:
                diff = config_diff(*((store.read_config(r) or {}).get("config", {}) for r in (first_run, run)))
                raise UserError(f"{first_run} and {run} are the same run with different configurations ({diff}); "
                                "report them apart")
            warnings.warn(f"{run} is also in {first}: the first copy is used", stacklevel=2)
        kept = folder[fresh]
        ids = kept.set_index(RUN_KEYS).index
        runs.append(kept)
        for kind in rows:
            d = store.load(directory, kind)
            rows[kind].append(d[d.set_index(RUN_KEYS).index.isin(ids)])
    return (pd.concat(runs, ignore_index=True),
            {kind: pd.concat(parts, ignore_index=True) for kind, parts in rows.items()})


def write_report(directories: Path | list[Path], out: Path, band: str = "ci", per_seed: bool = False, seed: int = 0,
                 reps: int = 2000) -> Path:
    """Read one or more results folders and write report.md, figures/ and tables/ under `out`."""
    if band not in BANDS:
        raise UserError(f"--band must be one of {', '.join(BANDS)}, got {band!r}")
    if reps <= 0:
        raise UserError(f"--reps must be positive, got {reps}")
    directories = [Path(d) for d in (directories if isinstance(directories, list) else [directories])]
    out = Path(out)
    runs, rows = merge(directories)
    evals, train, values = rows["evals"], rows["train"], rows["values"]
    figures, tables = out / "figures", out / "tables"
    tables.mkdir(parents=True, exist_ok=True)
    written = {"runs": runs}

    now = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    sources = ", ".join(f"`{d}`" for d in directories)
    md = [f"# Report: {' + '.join(d.resolve().name for d in directories)}", "",
          f"Made from {sources} on {now}. Returns are evaluation returns of the deterministic policy; a seed's "
          "score at a step is the mean over its evaluation episodes there. Steps are environment steps.", ""]
    md += runs_section(runs)
    if evals.empty:
        md += ["No evaluations have been written yet.", ""]
    else:
        refs = reference.load()
        scores = seed_scores(evals)
        perf = performance_table(scores, runs, refs)
        agg = aggregate_table(scores, seed, reps)
        poi = improvement_table(scores, seed, reps)
        written |= {"performance": perf, "aggregates": agg, "probability_of_improvement": poi}

        md += ["## Learning curves", "",
               image(learning_curves_figure(scores, refs, band, per_seed, figures), "learning curves"), "",
               "One panel per task; lines are the mean over seeds"
               + f"; band: {band_name(band)}"
               + ("; thin lines are single seeds" if per_seed else "")
               + ". Open markers with error bars (± std) are published numbers, coloured by agent and shaped by "
               "source, nudged sideways a little where several share a step.", ""]
        md += performance_section(perf)
        md += aggregates_section(agg, poi)
        md += ["### Sample efficiency", "", image(sample_efficiency_figure(scores, seed, reps, figures),
                                                  "IQM against steps"), "",
               "IQM of return / 1000 at each step where all of an agent's tasks were evaluated.", "",
               "### Performance profile", "", image(profile_figure(at_final(scores), seed, reps, figures),
                                                    "performance profile"), "",
               "Fraction of runs (averaged over tasks) whose final score exceeds τ.", ""]
        temperature = temperature_figure(train, band, figures) if not train.empty else None
        if temperature:
            md += ["## SAC temperature and entropy", "", image(temperature, "alpha and entropy"), "",
                   "From training episodes. `sac` learns α toward the target entropy −dim(A); `sac-fixed` keeps α "
                   "fixed and is shown for contrast.", ""]
        soft_agents = soft_critics(runs)
        for (base, key), members in sweeps(runs).items():
            path, table = sensitivity(scores, train, members, key, band, figures)
            written[f"sensitivity_{key}"] = table
            md += [f"## Sensitivity to {key}", "", image(path, f"sensitivity to {key}"), "",
                   f"`{base}` at {len(members)} values of {key} ({', '.join(f'{v:g}' for v in sorted(members.values()))}). "
                   "Solid: the seeds' final evaluation; dashed: each seed's mean over its last "
                   f"{LAST_EVALS} evaluations. Band: {band_name(band)}."
                   + (" The horizontal band is learned-α `sac`'s final return, the dotted line the mean of its "
                      "final α over seeds (train.parquet)." if key == "alpha" else ""), ""]
        over = overestimation_figure(scores, values, soft_agents, band, figures)
        if over:
            missing = sorted(a for a in scores["agent"].unique() if a in soft_agents and a not in set(values["agent"]))
            soft_text = ("Soft critics (SAC; the top row): Q(s0, a0) at a sampled first action against the soft "
                         "return Σ γ^t r_t − α Σ_{t≥1} γ^t log π(a_t|s_t) of the stochastic policy, from the extra "
                         "episodes each evaluation plays (`value_episodes`). ") if not values.empty else ""
            plain_text = ("Plain critics (TD3, DDPG): Q(s0, π(s0)) against the discounted return of the deterministic "
                          "evaluation episodes. ") if not scores[~scores["agent"].isin(soft_agents)].empty else ""
            md += ["## Q overestimation", "", image(over, "overestimation"), "",
                   "Each critic against the return it is trained to predict, measured by Monte Carlo on the policy it "
                   f"evaluates. {soft_text}{plain_text}Solid above dashed means the critic overestimates. "
                   f"Band: {band_name(band)}.", ""]
            if missing:
                md += [f"No soft-return measurements for {', '.join(missing)} (results made before `values.parquet`): "
                       "their soft critics are not compared with a plain return.", ""]
    if not evals.empty:
        md += compute_section(runs, evals)
    md += credits_section()
    for name, table in written.items():
        table.to_csv(tables / f"{name}.csv", index=False)
    md += ["Tables: " + ", ".join(f"[{name}.csv](tables/{name}.csv)" for name in written), ""]
    path = out / "report.md"
    path.write_text("\n".join(md))
    return path
