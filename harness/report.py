"""`harness report`: tables, figures and a report.md for one suite's results, finished or not.

A seed's score at a step is the mean of its evaluation episodes there; every statistic is then
across seeds (and, for aggregates, across tasks on return / 1000, since DMC returns lie in
[0, 1000]). Budgets are read at the last evaluation at or before the budget, from seeds whose
runs got that far; "final" is each (agent, task)'s furthest evaluation.

    <out>/report.md  <out>/figures/*.png|svg  <out>/tables/*.csv
"""

import json
import re
import textwrap
import warnings
import zlib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from datetime import datetime, timezone
from functools import cache
from pathlib import Path

import numpy as np
import scipy.stats
import pandas as pd
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.colors import to_hex
from matplotlib.figure import Figure
from matplotlib.legend_handler import HandlerTuple
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

from harness import reference, runstate, stats, store
from harness.errors import UserError

BUDGETS = {"100k": 100_000, "500k": 500_000, "1M": 1_000_000}
AGENT_ORDER = ("sac", "sac-fixed", "td3", "ddpg")
COLORS = {"sac": "tab:blue", "sac-fixed": "tab:purple", "td3": "tab:orange", "ddpg": "tab:green"}
# Neighbours far apart in hue: two arms of one agent take the first two and sit side by side.
EXTRA_COLORS = ("tab:red", "tab:cyan", "tab:olive", "tab:pink", "tab:brown", "tab:gray")
# plasma from purple to orange: its first tenth is sac's blue nearly, its last sixth too pale on white
SWEEP_COLORMAP, SWEEP_RANGE = "plasma", (0.12, 0.85)
MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")
RUN_KEYS = ["agent", "task", "seed"]
CELL_KEYS = ["agent", "task"]


def rng_for(seed: int, purpose: str) -> np.random.Generator:
    """An independent generator per computation, so one option (e.g. --band) never shifts another's draws."""
    return np.random.default_rng([seed, zlib.crc32(purpose.encode())])


def ordered(agents: Iterable[str]) -> list[str]:
    """Ours first, in a fixed order; then the rest with the numbers in their names compared as
    numbers, so a sweep's members come in the order of their values (alpha-3e-05, alpha-3, alpha-10)."""
    names = set(agents)
    return [a for a in AGENT_ORDER if a in names] + sorted(names - set(AGENT_ORDER), key=natural)


def natural(name: str) -> list:
    """`name` split into text and numbers (text at even places, numbers at odd), for sorting."""
    parts = re.split(r"(\d+(?:\.\d+)?(?:e[-+]?\d+)?)", name)
    return [float(p) if i % 2 else p for i, p in enumerate(parts)]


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
        rows.append({"agent": agent, "task": task, "seed": int(seed), "state": st.get("state", "unknown"),
                     "step": int(st.get("step", 0)), "planned_steps": cfg.get("steps"),
                     "reason": st.get("reason", ""), "precision": cfg.get("precision", ""),
                     "device": meta.get("device", ""), "base_agent": meta.get("base_agent", agent),
                     # What the report needs of the agent and the task; runs made before config.json kept them
                     # lack them (see `soft_critics` and `action_dims`).
                     "soft_critic": meta.get("soft_critic"), "act_dim": meta.get("act_dim"),
                     "config_hash": meta.get("config_hash"), "configured": bool(meta),
                     "overrides": json.dumps(meta.get("overrides", {}), sort_keys=True),
                     # Runs written before config.json kept `group_seeds` count as one group per cell.
                     "group": ",".join(map(str, meta.get("group_seeds", []))),
                     # The commit of the latest start; `starts` lists every start since config.json kept them.
                     "git_commit": meta.get("git_commit") or "",
                     "starts": json.dumps([{"step": s.get("step"), "time": s.get("time"),
                                            "git_commit": s.get("git_commit"), "cpu": (s.get("machine") or {}).get("cpu")}
                                           for s in meta.get("starts", [])]),
                     **run_protocol(meta)})
    return pd.DataFrame(rows)


def run_protocol(meta: dict) -> dict[str, str]:
    """A run's evaluation protocol in the terms of the published rows (`reference.PROTOCOL`), from its
    config.json; what the file does not record is "unknown". The harness's evaluations are
    evaluations, and its steps are environment steps (`config.LOOP_PARAMS`)."""
    cfg, protocol = meta.get("config", {}), meta.get("protocol", {})
    episodes = protocol.get("eval_episodes", cfg.get("eval_episodes"))
    repeat = cfg.get("action_repeat")
    return {"measure": "evaluation", "episodes": str(episodes) if episodes else reference.UNKNOWN,
            "policy": "deterministic" if str(protocol.get("eval_action", "")).startswith("deterministic")
            else reference.UNKNOWN,
            "action_repeat": str(repeat) if repeat else reference.UNKNOWN, "step_unit": "environment"}


def shared_protocol(runs: pd.DataFrame) -> dict[str, str]:
    """The protocol these runs share, field by field; a field on which they differ reads e.g. "5 or 10".
    Runs not started yet have no config.json to say theirs, and no returns it would describe."""
    started = runs[runs["configured"]]
    runs = started if len(started) else runs
    return {key: " or ".join(sorted(set(runs[key]))) for key in reference.PROTOCOL}


def return_label(protocol: dict[str, str]) -> str:
    """The y label of a return axis, naming how a seed's score is measured: 'return, 10 deterministic episodes'."""
    episodes, policy = protocol["episodes"], protocol["policy"]
    if episodes == reference.UNKNOWN:
        return "evaluation return"
    return f"return, {figure_text(episodes)} {'' if policy == reference.UNKNOWN else policy + ' '}episodes"


def protocol_text(protocol: dict[str, str]) -> str:
    """A protocol in words, for the report's prose: 'evaluation over 10 episodes of the deterministic policy
    per seed, action repeat 1, environment steps'."""
    unknown = reference.UNKNOWN
    episodes = "an unrecorded number of" if protocol["episodes"] == unknown else md_text(protocol["episodes"])
    policy = "" if protocol["policy"] == unknown else f" of the {protocol['policy']} policy"
    repeat = "action repeat not recorded" if protocol["action_repeat"] == unknown else \
        f"action repeat {md_text(protocol['action_repeat'])}"
    return f"{protocol['measure']} over {episodes} episodes{policy} per seed, {repeat}, {protocol['step_unit']} steps"


def seed_scores(evals: pd.DataFrame) -> pd.DataFrame:
    """Per (agent, task, seed, step): the mean over evaluation episodes of return, discounted return, Q(s0)."""
    cols = ["return", "discounted_return", "q_initial"]
    out = evals.groupby(RUN_KEYS + ["step"], as_index=False)[cols].mean()
    return out.sort_values(RUN_KEYS + ["step"]).reset_index(drop=True)


def done_only(scores: pd.DataFrame, runs: pd.DataFrame) -> pd.DataFrame:
    """The scores of done runs. A run still training, stopped or failed is partial: it stands in the
    curves with its evaluations so far, never in a final table, where its last step would pass for
    an end."""
    done = runs.loc[runs["state"] == "done", ["agent", "task", "seed"]].drop_duplicates()
    return scores.merge(done, on=["agent", "task", "seed"])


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


def published_at(refs: pd.DataFrame, ours: pd.Series, protocol: dict[str, str]) -> list[dict]:
    """Published means for this cell's agent and task at exactly its step, each as its text
    'label: mean ± std (n=k), z +1.2', its z (our mean's difference over the combined standard error)
    and whether its protocol differs from ours; the text adds '⚠ protocol: ...' with the fields that
    differ or that the source does not state."""
    hit = refs[(refs["agent"] == ours["agent"]) & (refs["task"] == ours["task"]) & (refs["env_steps"] == ours["step"])]
    out = []
    for _, r in hit.iterrows():
        spread = f" ± {r['std']:.1f}" if np.isfinite(r["std"]) else ""
        z = stats.welch_z(ours["mean"], ours["std"], ours["n_seeds"], r["mean_return"], r["std"], r["n_seeds"])
        z_text = f", z {z:+.1f}" if np.isfinite(z) else ""
        differs = reference.protocol_differences(r, protocol)
        flag = f" ⚠ protocol: {', '.join(differs)}" if differs else ""
        out.append({"text": f"{r['label']}: {r['mean_return']:.1f}{spread} (n={r['n_seeds']}){z_text}{flag}",
                    "z": z, "differs": bool(differs)})
    return out


def performance_table(scores: pd.DataFrame, runs: pd.DataFrame, refs: pd.DataFrame) -> pd.DataFrame:
    """Long table, one row per (budget, agent, task), with the published numbers at the same step."""
    planned = runs.groupby(CELL_KEYS)["planned_steps"].max()
    protocols = {key: shared_protocol(g) for key, g in runs.groupby(CELL_KEYS)}
    parts = []
    for label, vals in snapshots(scores).items():
        s = summarize(vals)
        if label != "final":
            s["step"] = BUDGETS[label]
        s.insert(0, "budget", label)
        s["planned_steps"] = pd.array([planned.get((a, t)) for a, t in zip(s["agent"], s["task"])], dtype="Int64")
        published = [published_at(refs, row, protocols[row["agent"], row["task"]]) for _, row in s.iterrows()]
        s["published"] = ["; ".join(p["text"] for p in ps) for ps in published]
        s["z_comparisons"] = [sum(np.isfinite(p["z"]) for p in ps) for ps in published]
        s["z_across_protocols"] = [sum(np.isfinite(p["z"]) and p["differs"] for p in ps) for ps in published]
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


def comparisons(agents: Iterable[str], renamed: dict[str, tuple[list[str], list[str]]]) -> list[tuple[str, str]]:
    """The pairs the probability of improvement compares: `sac` against every other agent, and the
    arms an agent was split into by configuration (see `arms`) against each other, each pair once."""
    names = ordered(agents)
    pairs = [("sac", other) for other in names if other != "sac"] if "sac" in names else []
    for _, members in renamed.values():
        present = [a for a in members if a in names]
        pairs += [(a, b) for i, a in enumerate(present) for b in present[i + 1:]]
    return pairs


def side_by_side(scores: pd.DataFrame, agent: str, other: str) -> dict[str, tuple[int, np.ndarray, np.ndarray]]:
    """Per task both agents have, the furthest step both reached and each one's seed returns there:
    a cell still training is held against where the other stood then, never against its end."""
    furthest = scores.groupby(CELL_KEYS)["step"].max()
    out = {}
    for task in sorted(set(scores.loc[scores["agent"] == agent, "task"])
                       & set(scores.loc[scores["agent"] == other, "task"])):
        step = int(min(furthest[agent, task], furthest[other, task]))
        at = at_budget(scores[scores["task"] == task], step)
        out[task] = (step, *(at.loc[at["agent"] == name, "return"].to_numpy() for name in (agent, other)))
    return out


def improvement_table(scores: pd.DataFrame, pairs: list[tuple[str, str]]) -> pd.DataFrame:
    """P(agent > other) for each pair over the tasks both have, with score intervals: at
    `final`, each task at the furthest step both sides reached; at a budget, where both reached it."""
    cols = ["budget", "agent", "other", "probability", "ci_low", "ci_high", "n_tasks"]
    rows = []
    for label, vals in snapshots(scores).items():
        for agent, other in pairs:
            if label == "final":
                both = [(a, b) for _, a, b in side_by_side(scores, agent, other).values()]
            else:
                mine, theirs = task_scores(vals, agent), task_scores(vals, other)
                both = [(mine[t], theirs[t]) for t in sorted(set(mine) & set(theirs))]
            if not both:
                continue
            p, lo, hi = stats.probability_of_improvement_ci([a for a, _ in both], [b for _, b in both])
            rows.append({"budget": label, "agent": agent, "other": other, "probability": p, "ci_low": lo,
                         "ci_high": hi, "n_tasks": len(both)})
    return pd.DataFrame(rows, columns=cols)


def pairs_table(scores: pd.DataFrame, pairs: list[tuple[str, str]], seed: int, reps: int) -> pd.DataFrame:
    """Each pair task by task where both stood (`side_by_side`): both sides' IQM with a percentile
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
    out = pd.DataFrame(rows, columns=["step", "mean", "lo", "hi", "n"])
    # Where no step has a value (an agent whose Q is NaN throughout), numbers still: matplotlib
    # cannot draw empty columns of no type.
    return out if rows else out.astype(float)


def one_seed(c: pd.DataFrame, band: str) -> bool:
    """Whether a `curve` has a step one seed alone reached: there a 'std' or 'ci' band has no width,
    and its figure must say so rather than look certain."""
    return band in ("std", "ci") and bool((c["n"] < 2).any())


def bandless(scores: pd.DataFrame, band: str) -> list[str]:
    """The learning curves ('agent on task') that `one_seed` finds, for report.md's caption."""
    return [f"{agent} on {task}" for (agent, task), g in scores.groupby(["agent", "task"])
            if one_seed(curve(g, "return", band), band)]


def bandless_note(cells: list[str]) -> str:
    """A caption's clause for `bandless` curves: named where they are few, counted where many."""
    if not cells:
        return ""
    named = ", ".join(cells) if len(cells) <= 3 else f"{len(cells)} curves"
    return f"; no band where one seed alone was evaluated ({named})"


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


def action_dims(runs: pd.DataFrame, tasks: Iterable[str]) -> dict[str, int | None]:
    """dim(A) of each task (SAC's target entropy is -dim(A)) as its runs' config.json gives it; for
    runs made before config.json kept it, that of the DeepMind Control task of that name, built by
    the harness; None, with one warning for all such tasks, where neither tells."""
    from harness.env import TASKS

    dims, untold = {}, []
    for task in tasks:
        said = runs.loc[(runs["task"] == task) & runs["configured"], "act_dim"].dropna()
        if len(said):
            dims[task] = int(said.iloc[0])
        elif task in TASKS:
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


YLIMS = ("task", "fixed")
FIXED_YLIM = (-25.0, 1025.0)  # DMC's 0–1000, with a margin so that a line at 0 or 1000 stays visible
LEGEND_WIDTH = 44  # characters of a legend label per line, so that a legend fits a panel's slot
TINY_SPAN = 50.0  # a return panel whose data spans less than this (5% of 0–1000) says so in its title


@dataclass(frozen=True)
class Style:
    """What every figure of one report shares: each agent's colour, the band around a mean, the y range
    of return axes ('task': each panel its own; 'fixed': 0–1000) and our protocol, which names the y axis."""
    colors: dict[str, str]
    band: str
    ylim: str
    protocol: dict[str, str]

    def color(self, agent: str) -> str:
        return self.colors[agent]


def palette(agents: Iterable[str], sweeps: dict[tuple[str, ...], dict[str, float]] | None = None) -> dict[str, str]:
    """A colour per agent: ours fixed in every report; the members of a base agent's sweeps
    (`sweeps`, keyed by base first) a sequential colormap in the order of their settings, so that a
    curve's colour reads as its setting; any other agents (variants, arms) the spare colours in
    order, so that no two agents of one report share a colour while there are spares left."""
    colors = {}
    settings: dict[str, dict[str, set[tuple[str, float]]]] = {}  # base -> member -> its (key, value)s
    for (base, key, *_), members in (sweeps or {}).items():
        for agent, value in members.items():
            settings.setdefault(base, {}).setdefault(agent, set()).add((key, value))
    for members in settings.values():
        # A grid member sits in one sweep per key: coloured over all of its base's members at once,
        # in the order of their settings, no two share a colour.
        in_order = sorted(members, key=lambda a: sorted(members[a]))
        for k, agent in enumerate(in_order):
            low, high = SWEEP_RANGE
            colors[agent] = to_hex(colormaps[SWEEP_COLORMAP](low + (high - low) * k / max(len(in_order) - 1, 1)))
    names = [a for a in ordered(agents) if a not in colors]
    spares = iter(EXTRA_COLORS * (1 + len(names) // len(EXTRA_COLORS)))
    return {**{a: COLORS[a] if a in COLORS else next(spares) for a in names}, **colors}


@dataclass
class Panels:
    """A figure of `n` panels laid out 3 across, each a stack of `rows` axes (axes[rows, n]), with
    optionally a narrow axes right of each panel sharing its y (`side`). The grid's unused slots
    are one axes for the legend (`spare`), so a figure has no empty slot."""
    fig: Figure
    axes: np.ndarray
    side: list[Axes]
    spare: Axes | None


def panels(n: int, width: float = 4.2, height: float = 3.2, rows: int = 1, side: float = 0.0) -> Panels:
    """`side` is the side axes' width as a fraction of its panel's (0: none)."""
    ncols = min(n, 3)
    nblocks = -(-n // ncols)
    fig = Figure(figsize=(width * ncols, height * nblocks * rows + 0.9), layout="constrained")
    grid = fig.add_gridspec(nblocks * rows, ncols)
    axes = np.empty((rows, n), dtype=object)
    sides = []
    for i in range(n):
        block, col = i // ncols, i % ncols
        for r in range(rows):
            slot = grid[block * rows + r, col]
            if side:
                inner = slot.subgridspec(1, 2, width_ratios=[1 - side, side], wspace=0.0)
                axes[r, i] = fig.add_subplot(inner[0])
                sides.append(fig.add_subplot(inner[1], sharey=axes[r, i]))
            else:
                axes[r, i] = fig.add_subplot(slot)
    spare = None
    if n % ncols:
        spare = fig.add_subplot(grid[(nblocks - 1) * rows:, n % ncols:])
        spare.axis("off")
    return Panels(fig, axes, sides, spare)


def figure_text(text: str) -> str:
    """Text from a results folder (a name, a setting) as a figure must draw it: each `$` escaped, so
    that matplotlib never reads it as mathtext, which stops the figure where it cannot parse it."""
    return text.replace("$", r"\$")


def finish_axis(ax: Axes, title: str | None = None, ylabel: str | None = None) -> None:
    ax.xaxis.set_major_formatter(FuncFormatter(fmt_steps))
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title)
    if ylabel:
        ax.set_ylabel(ylabel)


def return_axis(ax: Axes, style: Style, title: str, lo: float, hi: float) -> None:
    """A return axis: the report's y range, the protocol as its label, and a title that says where the
    data span under TINY_SPAN (humanoid-walk at 100k: 0–2 of 1000), which a per-task range would hide."""
    if style.ylim == "fixed":
        ax.set_ylim(*FIXED_YLIM)
    else:
        top = ax.get_ylim()[1]
        ax.set_ylim(bottom=-0.04 * top)  # returns are >= 0; cut published error bars that reach below
    if hi - lo < TINY_SPAN:
        title += f"\n(our returns span only {lo:.1f}–{hi:.1f} of 0–1000)"
    ax.set_title(title)
    ax.set_ylabel(return_label(style.protocol))
    ax.grid(alpha=0.3)


def stable_ids(svg: str) -> str:
    """Matplotlib names some SVG elements by a hash that includes Python object ids (clip paths),
    which differ from run to run: number every such id in order of appearance instead."""
    ids = dict.fromkeys(re.findall(r'id="([a-z][0-9a-f]{10})"', svg))
    names = {old: f"{old[0]}{i:010d}" for i, old in enumerate(ids)}
    return re.sub(r"\b[a-z][0-9a-f]{10}\b", lambda m: names.get(m.group(0), m.group(0)), svg) if names else svg


def save(fig: Figure, figures: Path, name: str) -> str:
    """Write name.png and name.svg; returns the PNG path relative to the report. The SVG carries no
    date and numbered element ids, so that the same results give the same file and a diff of a
    regenerated report shows only what changed. The saved area is the drawing's own extent, so a
    title wider than a one-panel figure is not cut off at its edges."""
    figures.mkdir(parents=True, exist_ok=True)
    fig.savefig(figures / f"{name}.png", dpi=110, bbox_inches="tight")
    svg = figures / f"{name}.svg"
    fig.savefig(svg, metadata={"Date": None}, bbox_inches="tight")
    svg.write_text(stable_ids(svg.read_text()))
    return f"figures/{name}.png"


Entry = tuple[object, str]  # a legend handle (an artist, or a tuple of them drawn side by side) and its label


def legend(grid: Panels, groups: list[list[Entry]]) -> None:
    """One legend for the figure, in its spare slot where it has one, else below the panels; each
    group of entries starts a new row (below) or follows the last (in the slot). Columns are capped
    by the width at hand, so that long labels are never cut off."""
    entries = [e for group in groups for e in group]
    longest = max(len(line) for _, label in entries for line in label.splitlines())
    handler = {tuple: HandlerTuple(ndivide=None)}
    if grid.spare is not None:
        width = grid.spare.get_position().width * grid.fig.get_figwidth()
        ncols = max(1, min(len(entries), int(width / (0.8 + 0.07 * longest))))
        grid.spare.legend(*zip(*entries), loc="center", ncols=ncols, frameon=False, fontsize=9, handler_map=handler)
        return
    ncols = max(1, min(max(len(g) for g in groups), int(grid.fig.get_figwidth() / (0.8 + 0.075 * longest))))
    rows: list[list[Entry]] = []
    for group in groups:
        rows += [group[i:i + ncols] for i in range(0, len(group), ncols)]
    blank = (Line2D([], [], alpha=0.0), " ")
    table = [row + [blank] * (ncols - len(row)) for row in rows]
    ordered_entries = [table[r][c] for c in range(ncols) for r in range(len(table))]  # matplotlib fills columns first
    # The legend below takes its height from the panels': grow the figure by it, so that a narrow
    # figure with a long legend (one task, many agents) keeps panels of the usual size.
    lines = sum(max(len(label.splitlines()) for _, label in row) for row in rows)
    grid.fig.set_figheight(grid.fig.get_figheight() + 0.21 * lines)
    grid.fig.legend(*zip(*ordered_entries), loc="outside lower center", ncols=ncols, frameon=False, fontsize=9,
                    handler_map=handler)


def agent_entries(agents: Iterable[str], style: Style) -> list[Entry]:
    return [(Line2D([], [], color=style.color(a), lw=2), figure_text(a)) for a in agents]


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


def sample_efficiency_figure(scores: pd.DataFrame, seed: int, reps: int, style: Style) -> Figure:
    """IQM across tasks against steps: how fast each agent gets good, not only where it ends."""
    fig = Figure(figsize=(6.4, 4.8), layout="constrained")
    ax = fig.subplots()
    agents = ordered(scores["agent"].unique())
    for agent in agents:
        c = iqm_curve(scores, agent, seed, reps)
        ax.plot(c["step"], c["iqm"], color=style.color(agent), lw=1.8)
        ax.fill_between(c["step"], c["lo"], c["hi"], color=style.color(agent), alpha=0.2, lw=0)
    finish_axis(ax, "IQM across tasks and seeds (95% stratified bootstrap CI)", "IQM of return / 1000")
    ax.set_xlabel("environment steps")
    legend(Panels(fig, np.array([[ax]]), [], None), [agent_entries(agents, style)])
    return fig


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
    legend(Panels(fig, np.array([[ax]]), [], None), [entries])
    return fig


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
                if one_seed(b, style.band):
                    lone.add(figure_text(f"{agent} on {task}"))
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


def soft_critics(runs: pd.DataFrame) -> set[str]:
    """The agents whose critic learns a soft value (SAC's, and variants of it): they are compared
    with soft returns, never with plain ones. A run's config.json says so (`soft_critic`); for a run
    made before it did, a built-in agent's class tells, and any other agent is taken as plain, with
    one warning: the report imports no code that a results folder names. Runs not started yet have
    no config.json, nor a critic to compare."""
    from agents import AGENTS

    soft, untold = set(), set()
    started = runs[runs["configured"]]
    for agent, base, said in started[["agent", "base_agent", "soft_critic"]].itertuples(index=False):
        if pd.isna(said) and base in AGENTS:
            said = AGENTS[base].cls.soft_value
        if pd.isna(said):
            untold.add(agent)
        elif said:
            soft.add(agent)
    if untold - soft:
        warnings.warn(f"the config.json of {', '.join(sorted(untold - soft))} does not say whether its critic is soft "
                      "(made before it did), and the report imports no agent code: compared with the plain "
                      "discounted return", stacklevel=2)
    return soft


def overestimation_figure(scores: pd.DataFrame, values: pd.DataFrame, soft_agents: set[str],
                          style: Style) -> Figure | None:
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
    grid = panels(len(tasks), rows=len(rows))
    agents = []
    lone: set[str] = set()
    for r, (data, target, label) in enumerate(rows):
        for i, task in enumerate(tasks):
            ax, t = grid.axes[r, i], data[data["task"] == task]
            for agent in ordered(t["agent"].unique()):
                agents.append(agent)
                g = t[t["agent"] == agent]
                for column, ls in (("q_initial", "-"), (target, "--")):
                    c = curve(g, column, style.band)
                    if one_seed(c, style.band):
                        lone.add(figure_text(f"{agent} on {task}"))
                    ax.plot(c["step"], c["mean"], color=style.color(agent), lw=1.6, ls=ls)
                    ax.fill_between(c["step"], c["lo"], c["hi"], color=style.color(agent), alpha=0.12, lw=0)
            finish_axis(ax, figure_text(task) if r == 0 else None, label)
            ax.set_xlabel("environment steps")
    styles = [(Line2D([], [], color="0.3", lw=1.6), "critic's Q at the first state"),
              (Line2D([], [], color="0.3", lw=1.6, ls="--"), "return it predicts, measured")]
    legend(grid, [agent_entries(ordered(set(agents)), style), styles])
    grid.fig.suptitle(f"Critic estimate vs the return it is trained to predict\n(mean over seeds; band: "
                      f"{band_name(style.band)}{bandless_note(sorted(lone))})")
    return grid.fig


Sweep = tuple[str, str, str]  # (base agent, swept key, the other keys' settings: '' for a one-key sweep)


def sweeps(runs: pd.DataFrame) -> dict[Sweep, dict[str, float]]:
    """The sweeps a report holds: (base agent, key, rest) -> {agent: value} for the variants of one
    base that set that numeric key and agree on every other key they set (`rest`, e.g. "tau = 0.01"),
    where there are at least two of them. A grid over several keys is one such slice per key and
    setting of the others."""
    found: dict[Sweep, dict[str, float]] = {}
    for agent, base, overrides in runs[["agent", "base_agent", "overrides"]].drop_duplicates().itertuples(index=False):
        settings = json.loads(overrides)
        for key, value in settings.items():
            # A foreign folder's config.json may say anything, NaN and Infinity included: only a
            # finite number can stand on the figure's axis.
            if isinstance(value, (int, float)) and not isinstance(value, bool) and np.isfinite(value):
                rest = ", ".join(f"{k} = {json.dumps(v)}" for k, v in sorted(settings.items()) if k != key)
                found.setdefault((base, key, rest), {})[agent] = float(value)
    return {k: v for k, v in found.items() if len(v) > 1}


LAST_EVALS = 3  # the sensitivity figure's second measure: the mean over each seed's last evaluations
REFERENCE = {"alpha": "sac"}  # a swept key's learned counterpart, drawn beside the sweep


def reference_for(key: str, rest: str) -> str | None:
    """The learned counterpart drawn beside a sweep of `key`; none for a slice of a grid (`rest`, the
    other keys' settings), since the counterpart ran with none of them."""
    return None if rest else REFERENCE.get(key)


def learned_alpha(train: pd.DataFrame, task: str, step: int) -> np.ndarray:
    """`sac`'s α per seed on `task` at its last training episode ending at or before `step`."""
    ends = train[(train["agent"] == "sac") & (train["task"] == task) & (train["step"] <= step)].dropna(subset=["alpha"])
    return ends.loc[ends.groupby("seed")["step"].idxmax(), "alpha"].to_numpy(float) if len(ends) else np.array([])


def sensitivity(scores: pd.DataFrame, train: pd.DataFrame, members: dict[str, float], key: str,
                style: Style, rest: str = "") -> tuple[Figure, pd.DataFrame]:
    """Final return (and the mean over the last LAST_EVALS evaluations) against the swept value, per
    task; for an alpha sweep, learned-alpha `sac` as a horizontal band and its final alpha marked.
    A slice of a grid (`rest`) has no reference (`reference_for`).

    Each task is read at the furthest step that every member and the reference reached, so a
    member still training is never set beside finished ones, and both measures hold the same seeds.
    """
    reference = reference_for(key, rest)
    name = {"alpha": "α"}.get(key, figure_text(key))
    swept_name = f"fixed {name}" if reference else name  # "fixed" only beside a learned counterpart
    d = scores[scores["agent"].isin([*members, reference])]
    tasks = sorted(d.loc[d["agent"].isin(members), "task"].unique())
    values = sorted(set(members.values()))
    log = values[0] > 0
    has_reference = reference is not None and (d["agent"] == reference).any()
    grid = panels(len(tasks), rows=2 if has_reference else 1, height=2.6 if has_reference else 3.2)
    rows = []
    entries: dict[str, object] = {}
    lone: set[str] = set()
    for i, task in enumerate(tasks):
        ax = grid.axes[0, i]
        t = d[d["task"] == task]
        step = int(t.groupby(RUN_KEYS)["step"].max().min())
        t = t[t["step"] <= step]
        final = t[t["step"] == step]
        recent = t[t.groupby(RUN_KEYS)["step"].rank(ascending=False, method="first") <= LAST_EVALS]
        recent = recent.groupby(RUN_KEYS, as_index=False)["return"].mean()
        lo, hi = np.inf, -np.inf
        title = f"{figure_text(task)}, at {fmt_steps(step)} steps"
        for data, ls, label in ((final, "-", "final evaluation"), (recent, "--", f"mean of last {LAST_EVALS}")):
            swept = data[data["agent"].isin(members)].assign(at=lambda x: x["agent"].map(members))
            c = curve(swept.rename(columns={"step": "at_step", "at": "step"}), "return", style.band)
            if one_seed(c, style.band):
                lone.add(f"{swept_name} on {figure_text(task)}")
            entries[f"{swept_name}: {label}"], = ax.plot(c["step"], c["mean"], color="0.2", ls=ls, marker="o", ms=4)
            ax.fill_between(c["step"], c["lo"], c["hi"], color="0.2", alpha=0.12, lw=0)
            lo, hi = min(lo, c["lo"].min()), max(hi, c["hi"].max())
            ref = data[data["agent"] == reference]
            ref_returns = ref["return"].to_numpy(float)
            for r in c.itertuples():
                mine = swept[swept["at"] == r.step]
                own = mine["return"].to_numpy(float)
                row = {"task": task, "agent": next(a for a, v in members.items() if v == r.step), key: r.step,
                       "measure": label, "step": step, "n_seeds": r.n, "mean": r.mean, "lo": r.lo, "hi": r.hi,
                       "band": style.band}
                if len(ref_returns):  # the difference from the learned counterpart: Welch, and paired by seed
                    diff_lo, diff_hi = stats.welch_interval(own, ref_returns)
                    pairs = mine.merge(ref, on="seed", suffixes=("", "_ref"))
                    pair_lo, pair_hi = stats.paired_interval(pairs["return"], pairs["return_ref"])
                    by_seed = pairs.sort_values("seed")
                    seed_diffs = (by_seed["return"] - by_seed["return_ref"]).to_numpy(float)
                    # The paired interval's centre: the mean over the seeds both sides have, which
                    # parts from the difference of means where a seed is missing on one side.
                    paired_mean = float(seed_diffs.mean()) if len(seed_diffs) else np.nan
                    # How many seeds agree with its sign: a paired interval that one seed apart
                    # could fool (its weak case, in `sensitivity_rows`) needs most of them.
                    mean_sign = np.sign(paired_mean) if len(seed_diffs) else 0.0
                    row |= {f"minus_{reference}": r.mean - ref_returns.mean(), "diff_lo": diff_lo, "diff_hi": diff_hi,
                            "n_pairs": len(pairs), "paired_mean": paired_mean, "paired_lo": pair_lo, "paired_hi": pair_hi,
                            "pair_correlation": pairs["return"].corr(pairs["return_ref"]) if len(pairs) > 2 else np.nan,
                            "by_seed": " ".join(f"{d:+.1f}" for d in seed_diffs),
                            "same_sign": int((np.sign(seed_diffs) == mean_sign).sum()) if mean_sign else 0}
                    row["reading"] = reading(row)
                rows.append(row)
            if len(ref):
                ref_curve = curve(ref.assign(step=0), "return", style.band)
                if one_seed(ref_curve, style.band):
                    lone.add(f"{reference} on {figure_text(task)}")
                b = ref_curve.iloc[0]
                ax.axhspan(b["lo"], b["hi"], color=style.color(reference), alpha=0.12, lw=0)
                entries[f"learned {name} ({reference}): {label}"] = ax.axhline(b["mean"], color=style.color(reference),
                                                                             lw=1.5, ls=ls)
                lo, hi = min(lo, b["lo"]), max(hi, b["hi"])
                rows.append({"task": task, "agent": reference, "measure": label, "step": step, "n_seeds": int(b["n"]),
                             "mean": b["mean"], "lo": b["lo"], "hi": b["hi"], "band": style.band})
        alphas = learned_alpha(train, task, step) if key == "alpha" and reference else np.array([])
        if len(alphas):
            # On a log axis the geometric mean is the centre; the span shows every seed's final alpha.
            centre = float(np.exp(np.log(alphas).mean()))
            for axis in grid.axes[:, i]:
                axis.axvspan(alphas.min(), alphas.max(), color=style.color(reference), alpha=0.15, lw=0)
                entries["where learned α ends: geometric mean, span over seeds"] = axis.axvline(
                    centre, color=style.color(reference), ls=":", lw=1.5)
            title += f"\nlearned α ends at {centre:.2g} ({alphas.min():.2g}–{alphas.max():.2g})"
            for r in rows:  # how far each member sits from where learning put α, in decades
                if r["task"] == task and r["agent"] in members:
                    r["decades_from_learned"] = float(np.log10(r[key] / centre))
            rows.append({"task": task, "agent": reference, "measure": f"final {key}, geometric mean over seeds",
                         key: centre, "step": step, "n_seeds": len(alphas), "lo": alphas.min(), "hi": alphas.max()})
        return_axis(ax, style, title, lo, hi)
        if has_reference:
            # The study's question read directly: each member's difference from the reference, with
            # the interval paired by seed (sensitivity_rows says why), against a line at 0.
            below = grid.axes[1, i]
            diffs = [r for r in rows if r["task"] == task and r["measure"] == "final evaluation"
                     and r["agent"] != reference and np.isfinite(r.get("paired_mean", np.nan))]
            below.axhline(0, color=style.color(reference), lw=1.2)
            if diffs:  # a task may have members but no reference runs yet
                gap = np.array([r["paired_mean"] for r in diffs])
                err = np.array([[r["paired_lo"] for r in diffs], [r["paired_hi"] for r in diffs]]) - gap
                entries[f"fixed {name} − learned, final evaluation: mean over seeds with paired 95% t interval"] = (
                    below.errorbar([r[key] for r in diffs], gap, yerr=np.abs(err), fmt="o", color="0.2", ms=4,
                                   capsize=3, lw=1.2))
            below.set_ylabel(f"{swept_name} − {reference} (return)")
            below.grid(alpha=0.3)
        for axis in grid.axes[:, i]:
            if log:
                axis.set_xscale("log")
                axis.set_xlim(values[0] / 1.6, values[-1] * 1.6)
            axis.set_xticks(values, [f"{v:g}" for v in values])
            axis.xaxis.set_minor_formatter(NullFormatter())
        grid.axes[-1, i].set_xlabel(swept_name + (" (log scale)" if log else ""))
    legend(grid, [[(handle, label) for label, handle in entries.items()]])
    grid.fig.suptitle(f"Sensitivity to {name}" + (f" at {figure_text(rest)}" if rest else "")
                      + f"\n(mean over seeds; band: {band_name(style.band)}{bandless_note(sorted(lone))})")
    table = pd.DataFrame(rows)
    # Counts stay whole numbers in the CSV although the reference's rows have none.
    return grid.fig, table.astype({c: "Int64" for c in ("n_pairs", "same_sign") if c in table})


# ---------------------------------------------------------------- markdown


# Characters markdown or HTML reads as markup: a table's |, a tag's <, a link's [, a code span's `,
# emphasis, math, an entity, a heading. `_` is left alone: within a word (value_episodes) it is text.
MARKUP = re.compile(r"([\\`*\[\]<>|$~&#])")
# Line breaks, which would end a table row or start a heading, and other control characters.
CONTROL = re.compile(r"[\x00-\x1f\x7f\x85\u2028\u2029]")


def md_text(text: object, code: bool = False) -> str:
    """Text from a results folder (a name, a reason, a setting, a CPU) as report.md must hold it: on
    one line, and shown as it is, never read as markup; every such text goes through here. `code`
    makes it a code span, fenced by more backticks than it holds in a row (escapes do not work there)."""
    text = CONTROL.sub(" ", str(text))
    if not code:
        return MARKUP.sub(r"\\\1", text)
    fence = "`" * (1 + max(map(len, re.findall("`+", text)), default=0))
    pad = " " if text.startswith("`") or text.endswith("`") else ""
    return f"{fence}{pad}{text}{pad}{fence}"


def md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def file_name(text: str) -> str:
    """A setting's name from a results folder as part of a figure's or table's file name: what is not a
    letter, digit, '.', '+' or '-' becomes '_', so that it can make no path and break no line."""
    return re.sub(r"[^A-Za-z0-9.+-]+", "_", text)[:100]


def image(path: str, alt: str) -> str:
    return f"![{alt}]({path}) ([SVG]({path.removesuffix('.png')}.svg))"


def runs_section(runs: pd.DataFrame) -> list[str]:
    counts = runs["state"].value_counts()
    summary = ", ".join(f"{counts[s]} {s}" for s in runstate.STATES if s in counts)
    tasks = sorted(runs["task"].unique())
    rows = []
    for agent in ordered(runs["agent"].unique()):
        row = [md_text(agent)]
        for task in tasks:
            c = runs[(runs["agent"] == agent) & (runs["task"] == task)]["state"].value_counts()
            row.append(", ".join(f"{c[s]} {s}" for s in runstate.STATES if s in c) or "-")
        rows.append(row)
    plural = "" if len(runs) == 1 else "s"
    out = ["## Runs", "", f"{len(runs)} run{plural}: {summary}. Seeds per cell and their state:", "",
           md_table(["agent", *map(md_text, tasks)], rows), ""]
    unfinished = runs[runs["state"] != "done"]
    if len(unfinished):
        out += ["Runs not known to be done (partial: their evaluations so far are in the curves, and in no table; "
                "tables say how many seeds each cell holds):",
                "", md_table(["agent", "task", "seed", "state", "step", "reason"],
                             [[md_text(r.agent), md_text(r.task), r.seed, md_text(r.state),
                               f"{r.step:,} / {int(r.planned_steps):,}" if pd.notna(r.planned_steps) else f"{r.step:,}",
                               md_text((r.reason or "")[:120])]
                              for r in unfinished.itertuples()]), ""]
    else:
        out += ["All runs are done.", ""]
    return out


def comparisons_text(g: pd.DataFrame) -> str:
    """How many z values one table shows and how many of them cross protocols, and what that many
    comparisons mean: about one in twenty reaches |z| ≥ 2 by chance alone, more with few seeds."""
    n, across = int(g["z_comparisons"].sum()), int(g["z_across_protocols"].sum())
    if n == 0:
        return "This table shows no z."
    plural = "s" if n != 1 else ""
    return (f"This table makes {n} comparison{plural} with a z, {across} of them across protocols (⚠). Were no "
            f"published mean truly different from ours, about {n / 20:.1f} of them would still reach |z| ≥ 2 by "
            "chance alone, and more with so few seeds, whose z has heavier tails than a normal one.")


def performance_section(perf: pd.DataFrame, protocol: dict[str, str]) -> list[str]:
    out = ["## Final performance", "",
           f"Ours: {protocol_text(protocol)}. Evaluation return across seeds: mean ± std (ddof 1), median and IQM. "
           "`seeds` is the number of seeds in the cell. Published numbers are at the same environment step "
           "(mean ± std across their seeds); z is our mean minus theirs over the combined standard error "
           "√(s₁²/n₁ + s₂²/n₂), shown where both sides have a std and at least 2 seeds; with so few seeds it is "
           "a rough guide, not a significance test. ⚠ marks a published number measured otherwise than ours, "
           "with the fields that differ (? where its source does not say); the protocol of each source is under "
           "Published references.", ""]
    for label, g in perf.groupby("budget", sort=False):
        title = "At each cell's final evaluation" if label == "final" else f"At {label} steps"
        rows = []
        for r in g.itertuples():
            step = f"{r.step:,}" + (f" / {int(r.planned_steps):,}" if label == "final" and pd.notna(r.planned_steps)
                                    else "")
            mean_std = fmt(r.mean) + (f" ± {fmt(r.std)}" if np.isfinite(r.std) else "")
            rows.append([md_text(r.agent), md_text(r.task), r.n_seeds, step, mean_std, fmt(r.median), fmt(r.iqm),
                         r.published.replace("; ", "<br>") or "-"])
        step_col = "step / planned" if label == "final" else "step"
        out += [f"### {title}", "", md_table(["agent", "task", "seeds", step_col, "mean ± std", "median", "IQM",
                                              "published"], rows), "", comparisons_text(g), ""]
    return out


POI_INTERVAL = ("a score interval (Newcombe 2006, method 5) rather than a bootstrap: at 5 seeds a side a percentile "
                "bootstrap collapses to [1, 1] once no runs overlap and then seldom covers, where this one stays near "
                "95% (`tests/test_stats.py` measures both; it fell to 0.88 where one side's spread was ten times the "
                "other's). With 5 runs a side all above the other's, it reads about [0.64, 1] on one task.")


def reading(r: Mapping[str, float]) -> str:
    """What one member's row shows against the reference, by the α study's pre-registered rule
    (reports/alpha-100k/README.md): a difference counts where the paired interval leaves out 0 and at
    least four fifths of the pairs share its sign; where fewer agree, one seed apart may have fooled
    the paired interval, and Welch's decides. A paired interval that holds 0 is a match, with its
    half-width as the study's precision there, not a proof of equality."""
    lo, hi = r["paired_lo"], r["paired_hi"]
    if not np.isfinite(lo):
        return "-"
    if lo <= 0 <= hi:
        return f"matches (half-width {(hi - lo) / 2:.1f})"
    if 5 * r["same_sign"] >= 4 * r["n_pairs"]:
        return f"{'higher' if lo > 0 else 'lower'} (paired)"
    if r["diff_lo"] > 0 or r["diff_hi"] < 0:
        return f"{'higher' if r['diff_lo'] > 0 else 'lower'} (Welch; the seeds disagree)"
    return "not shown (the seeds disagree; Welch holds 0)"


def sensitivity_rows(table: pd.DataFrame, key: str) -> list[str]:
    """Each member at its task's final evaluation against the learned counterpart, as a markdown table
    with both intervals of the difference and the count of comparisons it makes."""
    reference = REFERENCE.get(key)
    rows = table[(table["measure"] == "final evaluation") & (table["agent"] != reference)]
    if reference is None or f"minus_{reference}" not in rows or rows[f"minus_{reference}"].isna().all():
        return []
    rows = rows[rows[f"minus_{reference}"].notna()]  # a task with members but no reference runs has no row

    def interval(lo: float, hi: float) -> str:
        return f"[{lo:+.1f}, {hi:+.1f}]" if np.isfinite(lo) else "-"

    decades = "decades_from_learned" in rows and rows["decades_from_learned"].notna().any()
    body = [[r.task, f"{r[key]:g}", *([f"{r.decades_from_learned:+.2f}" if np.isfinite(r.decades_from_learned) else "-"] if decades else []), f"{int(r.step):,}",
             int(r.n_seeds), f"{r['mean']:.1f}",
             f"{r[f'minus_{reference}']:+.1f}", interval(r.diff_lo, r.diff_hi),
             f"{r.paired_mean:+.1f} {interval(r.paired_lo, r.paired_hi)} ({int(r.n_pairs)}"
             + (f", r = {r.pair_correlation:.2f})" if np.isfinite(r.pair_correlation) else ")"),
             f"{r.by_seed} ({int(r.same_sign)}/{int(r.n_pairs)})", r.reading]
            for _, r in rows.iterrows()]
    n = len(body)
    name = {"alpha": "α"}.get(key, key)
    return [f"Each fixed {name} at its task's final evaluation above, against `{reference}` there: the difference "
            "of mean returns with two 95% t intervals. Welch's treats the two sides as independent samples. The "
            "paired one takes the difference seed by seed, centred on its mean over the seeds both sides have (the "
            "difference of means unless a seed is missing on one side): seeds are independent draws, so their pairs are too, "
            "and where a seed's two runs share its random streams they move together, which narrows it (under one "
            "seeding scheme, arms that differ only in a scalar such as α draw the same initial weights, warm-up "
            "actions and environment starts); r is the correlation of the pairs. Its weak case: where one "
            "arm's seeds fail now and then, five seeds often hold no failure and it sits tight around the "
            "others (coverage about 0.7 at one failure in five, simulated in `tests/test_stats.py`, against Welch's "
            "0.89): read its row's differences by seed before trusting it where one stands apart; beside them, how many "
            "seeds share the sign of the mean difference. "
            + "Reading, by the rule the α study fixed before its results: a difference is shown where the paired "
            "interval leaves out 0 and at least four fifths of the pairs share its sign, and where fewer do, only if "
            "Welch's leaves out 0 too; \"matches\" means the paired interval holds 0, with its half-width beside it: "
            "differences beyond the interval's ends are ruled out, smaller ones are not. "
            + (f"Decades from learned {name}: log₁₀ of the member's {name} over the geometric mean of learned "
               f"{name}'s final values on that task (−1: ten times smaller). " if decades else "") +
            f"The table makes {n} comparison{'s' if n != 1 else ''}: were every member alike to `{reference}`, "
            f"about {0.05 * n:.1f} of the intervals of either kind would still leave out 0 by chance alone.", "",
            md_table(["task", name, *([f"decades from learned {name}"] if decades else []), "step", "seeds", "mean",
                      f"− {reference}", "Welch 95%", "paired: mean, 95% (pairs, r)", "by seed (same sign)", "reading"],
                     body), ""]


def pairs_section(pairs: pd.DataFrame) -> list[str]:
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
            f"{0.05 * n:.1f} of its A − B intervals would still leave out 0 by chance alone.", "",
            md_table(["task", "A", "B", "step", "seeds", "IQM of A", "IQM of B", "A − B (mean)", "P(A > B)"], rows),
            ""]


def aggregates_section(agg: pd.DataFrame, poi: pd.DataFrame, reps: int) -> list[str]:
    out = ["## Aggregates across tasks", "",
           "On return / 1000, by rliable's definitions: the mean and the median across tasks are of the per-task "
           "mean scores, IQM and the optimality gap pool every run of every task. 95% percentile CIs from a "
           f"stratified bootstrap ({reps:,} resamples, seeds resampled within each task). With 5 seeds a task "
           "they cover less often than 95%: resampling 5 seeds scales each task's variance by (5 − 1)/5 and "
           "takes no account of the spread being estimated from 5; at 5 tasks × 5 seeds the mean's interval "
           "covered about 0.89 and the median's 0.86 in simulation (`tests/test_stats.py`). Optimality gap: "
           "mean of max(0, 1 − score), lower is better. A budget row appears only where every task of that "
           "agent reached the budget.", ""]
    metrics = list(stats.AGGREGATES)
    for label, g in agg.groupby("budget", sort=False):
        rows = []
        for agent, a in g.groupby("agent", sort=False):
            by = a.set_index("metric")
            rows.append([md_text(agent),
                         *(f"{by.at[m, 'value']:.3f} [{by.at[m, 'ci_low']:.3f}, {by.at[m, 'ci_high']:.3f}]"
                           for m in metrics), int(a["n_tasks"].iloc[0]), int(a["n_runs"].iloc[0])])
        title = "At the final evaluation" if label == "final" else f"At {label} steps"
        out += [f"### {title}", "",
                md_table(["agent", *metrics, "tasks", "runs"], rows), ""]
    if len(poi):
        pairs, budgets = len(poi[["agent", "other"]].drop_duplicates()), poi["budget"].nunique()
        out += ["### Probability of improvement", "",
                "P(a run of A scores higher than a run of B), averaged over the tasks both have (ties count ½; at "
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


def seed_list(seeds: Iterable[int]) -> str:
    """Seeds as runs of consecutive numbers: [0, 1, 2, 4] -> '0–2, 4'."""
    out: list[list[int]] = []
    for seed in sorted(seeds):
        if out and seed == out[-1][-1] + 1:
            out[-1].append(seed)
        else:
            out.append([seed])
    return ", ".join(f"{r[0]}–{r[-1]}" if len(r) > 1 else f"{r[0]}" for r in out)


def short_commit(commit: str | None) -> str:
    if not commit:
        return "?"
    return commit[:8] + ("+dirty" if commit.endswith("+dirty") else "")


def run_groups(runs: pd.DataFrame) -> Iterable[tuple[str, str, pd.DataFrame]]:
    """(agent, task, runs) for each run group, in the report's order; runs without `group_seeds`
    count as one group per cell."""
    order = ordered(runs["agent"])
    for (agent, task, _), g in sorted(runs.groupby(["agent", "task", "group"]),
                                      key=lambda kv: (order.index(kv[0][0]), kv[0][1], kv[1]["seed"].min())):
        yield agent, task, g


def starts_table(runs: pd.DataFrame) -> pd.DataFrame:
    """Every start of every run group, the first included, from config.json's `starts` (the seeds of a
    group start together). Older runs kept fewer: a group whose first recorded start is past step 0
    says that its earlier starts were not recorded, and one with no `starts` at all shows only the
    commit config.json names, its latest start's."""
    rows = []
    for agent, task, g in run_groups(runs):
        seeds = seed_list(g["seed"])
        starts = json.loads(g["starts"].iloc[0])
        if not starts:
            rows.append({"agent": agent, "task": task, "seeds": seeds, "step": None, "time": None,
                         "git_commit": short_commit(g["git_commit"].iloc[0]), "cpu": None,
                         "note": "starts not recorded; the commit is the latest start's"})
        for k, start in enumerate(starts):
            note = "earlier starts not recorded" if k == 0 and (start["step"] or 0) > 0 else ""
            rows.append({"agent": agent, "task": task, "seeds": seeds, "step": start["step"],
                         "time": (start["time"] or "")[:16].replace("T", " "),
                         "git_commit": short_commit(start["git_commit"]), "cpu": start["cpu"], "note": note})
    columns = ["agent", "task", "seeds", "step", "time", "git_commit", "cpu", "note"]
    return pd.DataFrame(rows, columns=columns).astype({"step": "Int64"})


def compute_section(runs: pd.DataFrame, evals: pd.DataFrame, starts: pd.DataFrame) -> list[str]:
    """Wall time and throughput per cell, from the evaluations' cumulative wall clock, and every start of
    every run group (`starts_table`)."""
    last = evals.groupby(RUN_KEYS).agg(wall=("wall_time_s", "max"), evaluated=("step", "max")).reset_index()
    cells = runs.merge(last, on=RUN_KEYS)
    rows, total = [], 0.0
    groups, order = cells.groupby(CELL_KEYS), ordered(cells["agent"])
    for agent, task in sorted(groups.groups, key=lambda key: (order.index(key[0]), key[1])):
        g = groups.get_group((agent, task))
        # Seeds that train together take their slowest seed's time; a cell's seeds may have been
        # trained as several groups one after another (`--seed-list`), whose times add up.
        hours = g.groupby("group")["wall"].max().sum() / 3600
        total += hours
        steps_per_s = g["evaluated"].sum() / (hours * 3600) if hours > 0 else np.nan
        rows.append([md_text(agent), md_text(task), len(g), g["group"].nunique(), f"{g['evaluated'].min():,}",
                     fmt(hours, 2), fmt(steps_per_s, 0), md_text(" ".join(sorted(set(g["precision"]))))])
    start_rows = [[md_text(r.agent), md_text(r.task), r.seeds, "-" if pd.isna(r.step) else f"{int(r.step):,}",
                   *("-" if pd.isna(v) else md_text(v) for v in (r.time, r.git_commit, r.cpu)), r.note]
                  for r in starts.itertuples()]
    return ["## Compute", "",
            "Wall time of each cell up to its last evaluation (its seeds train together, or as several groups whose "
            "times add up), training and evaluation included, summed over the stretches of a resumed run: "
            f"{total:.1f} h in all. Steps/s counts every seed's environment steps.", "",
            md_table(["agent", "task", "seeds", "groups", "step", "hours", "steps/s", "precision"], rows), "",
            "### Starts", "",
            "Every start of every run group, from `config.json`, the first at step 0. Runs made before "
            "`config.json` kept every start have fewer on record; their rows say so.", "",
            md_table(["agent", "task", "seeds", "step", "time (UTC)", "commit", "CPU", "note"], start_rows), ""]


def credits_section() -> list[str]:
    lic = reference.licenses()
    rows = [[r["label"], r["source"], r["license"],
             *(r[key].replace(reference.UNKNOWN, "?") for key in reference.PROTOCOL)] for _, r in lic.iterrows()]
    return ["## Published references", "",
            "From `harness/data/published_returns.csv` (see `harness/data/README.md`), with each source's protocol "
            "as it states it (? where it does not): whether the number is an evaluation or a logged episode, the "
            "episodes per seed it averages, the evaluation policy, the action repeat and what a step counts. Read "
            "each row's `note` too before comparing. Points beyond our last evaluated step are left off the "
            "figures but stay in the tables.", "",
            md_table(["label", "source", "licence", *reference.PROTOCOL.values()], rows), ""]


def arms(runs: pd.DataFrame, directories: list[Path]) -> dict[str, tuple[list[str], list[str]]]:
    """Agents whose runs meet in two folders with different configurations, renamed in place after the
    settings that differ (as a sweep names its members: `sac` -> `sac.precision-bf16`, with those
    settings as its overrides), so that a report over both shows each configuration as an arm of its
    own, never mixed. Returns each renamed agent's differing keys and its arms' names."""
    from harness.suite import value_name

    def config(row: pd.Series) -> dict:
        run = store.run_dir(directories[row["folder"]].parent, directories[row["folder"]].name, row["agent"],
                            row["task"], row["seed"])
        return (store.read_config(run) or {}).get("config", {})

    differing: dict[str, set[str]] = {}
    for (agent, task, seed), g in runs.groupby(RUN_KEYS):
        if g["config_hash"].nunique() < 2:
            continue
        configs = [config(r) for _, r in g.iterrows()]
        keys = {k for k in set().union(*configs) if len({json.dumps(c.get(k)) for c in configs}) > 1}
        if not keys:
            raise UserError(f"{agent}/{task}/seed={seed}: the same configuration under different hashes in "
                            f"{', '.join(str(directories[i]) for i in g['folder'])}; report them apart")
        differing.setdefault(agent, set()).update(keys)
    out = {}
    for agent, keys in differing.items():
        mine = runs.index[runs["agent"] == agent]
        for i in mine:
            cfg = config(runs.loc[i])
            settings = {k: cfg.get(k) for k in sorted(keys)}
            runs.loc[i, "agent"] = agent + "".join(f".{k}-{value_name(v) if k in cfg else 'unset'}"
                                                   for k, v in settings.items())
            runs.loc[i, "overrides"] = json.dumps({**json.loads(runs.loc[i, "overrides"]), **settings}, sort_keys=True)
        out[agent] = (sorted(keys), sorted(set(runs.loc[mine, "agent"])))
    return out


def published_for_arms(refs: pd.DataFrame, renamed: dict[str, tuple[list[str], list[str]]]) -> pd.DataFrame:
    """Published numbers with each of an agent's arms (see `arms`) standing where the agent did: every
    arm is the published agent run one way or another, so each is held against the same numbers."""
    extra = [refs[refs["agent"] == agent].assign(agent=arm) for agent, (_, names) in renamed.items() for arm in names]
    return pd.concat([refs[~refs["agent"].isin(list(renamed))], *extra], ignore_index=True)


def merge(directories: list[Path], agents: list[str] | None = None) -> tuple[
        pd.DataFrame, dict[str, pd.DataFrame], dict[str, tuple[list[str], list[str]]]]:
    """Runs and their rows (evals, train, values) from several results folders, as one, and the agents
    renamed into arms (`arms`) because their runs differ in configuration between folders. The same
    run with the same configuration in two folders is kept once, the first folder's copy. `agents`,
    where given, keeps only those agents' runs (named as in the folders, before any split into arms)."""
    runs = pd.concat([read_runs(d).assign(folder=i) for i, d in enumerate(directories)], ignore_index=True)
    if agents is not None:
        missing = sorted(set(agents) - set(runs["agent"]))
        if missing:
            raise UserError(f"--agents: no runs of {', '.join(missing)} in {', '.join(map(str, directories))} "
                            f"(agents there: {', '.join(ordered(runs['agent'].unique()))})")
        runs = runs[runs["agent"].isin(agents)].reset_index(drop=True)
    # A run not started yet has no configuration; where another folder holds it with one, it is
    # that folder's run, and must not become an arm of its own.
    known = runs["config_hash"].notna()
    placeholder = ~known & runs.set_index(RUN_KEYS).index.isin(runs[known].set_index(RUN_KEYS).index)
    runs = runs[~placeholder].reset_index(drop=True)
    original = runs["agent"].copy()
    renamed = arms(runs, directories)
    for _, r in runs[runs.duplicated(RUN_KEYS)].iterrows():
        first = runs.loc[(runs[RUN_KEYS] == r[RUN_KEYS]).all(axis=1), "folder"].iloc[0]
        warnings.warn(f"{r['agent']}/{r['task']}/seed={r['seed']} in {directories[r['folder']]} is also in "
                      f"{directories[first]}: the first copy is used", stacklevel=2)
    keep = ~runs.duplicated(RUN_KEYS)
    rows = {}
    for kind in store.SCHEMAS:
        parts = []
        for i, directory in enumerate(directories):
            mine = runs[keep & (runs["folder"] == i)]
            names = dict(zip(zip(original[mine.index], mine["task"], mine["seed"]), mine["agent"]))
            d = store.load(directory, kind)
            d = d[d.set_index(RUN_KEYS).index.isin(list(names))]
            parts.append(d.assign(agent=[names[key] for key in zip(d["agent"], d["task"], d["seed"])]))
        rows[kind] = pd.concat(parts, ignore_index=True)
    return runs[keep].drop(columns="folder").reset_index(drop=True), rows, renamed


def write_report(directories: Path | list[Path], out: Path, band: str = "ci", per_seed: bool = False, seed: int = 0,
                 reps: int = 2000, ylim: str = "task", agents: list[str] | None = None) -> Path:
    """Read one or more results folders and write report.md, figures/ and tables/ under `out`
    (only `agents`' runs, where given). The whole report is written before any of it reaches
    `out` (`store.staged`): a full disk leaves the previous report there whole."""
    if band not in BANDS:
        raise UserError(f"--band must be one of {', '.join(BANDS)}, got {band!r}")
    if ylim not in YLIMS:
        raise UserError(f"--ylim must be one of {', '.join(YLIMS)}, got {ylim!r}")
    if reps <= 0:
        raise UserError(f"--reps must be positive, got {reps}")
    if seed < 0:
        raise UserError(f"--seed must not be negative (numpy seeds the bootstrap with it), got {seed}")
    directories = [Path(d) for d in (directories if isinstance(directories, list) else [directories])]
    out = Path(out)
    store.check_output(out)
    runs, rows, renamed = merge(directories, agents)
    with store.staged(out) as folder:
        compose(folder, directories, runs, rows, renamed, band, per_seed, seed, reps, ylim)
    return out / "report.md"


def compose(folder: Path, directories: list[Path], runs: pd.DataFrame, rows: dict[str, pd.DataFrame],
            renamed: dict[str, tuple[list[str], list[str]]], band: str, per_seed: bool, seed: int, reps: int,
            ylim: str) -> None:
    """Write report.md, figures/ and tables/ of merged runs (`merge`) into `folder`."""
    from harness import seedcount  # built on this module's scores, so imported once this one is loaded

    evals, train, values = rows["evals"], rows["train"], rows["values"]
    figures, tables = folder / "figures", folder / "tables"
    tables.mkdir(parents=True, exist_ok=True)
    written = {"runs": runs.drop(columns=["soft_critic", "act_dim"])}  # read by the figures; config.json keeps them
    protocol = shared_protocol(runs)
    swept = sweeps(runs)
    style = Style(palette(runs["agent"], swept), band, ylim, protocol)
    y_range = "each panel its own y range" if ylim == "task" else "every return axis 0–1000"

    now = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    sources = ", ".join(md_text(d, code=True) for d in directories)
    md = [f"# Report: {' + '.join(md_text(d.resolve().name) for d in directories)}", "",
          f"Made from {sources} on {now}. Returns: {protocol_text(protocol)} (from the runs' `config.json`); a "
          "seed's score at a step is the mean over its evaluation episodes there.", ""]
    md += runs_section(runs)
    for agent, (keys, names) in renamed.items():
        md += [f"{md_text(agent, code=True)} ran with other settings of {md_text(', '.join(keys))} in one folder "
               "than in another, for the same tasks and seeds: each setting is an agent of its own here "
               f"({', '.join(md_text(a, code=True) for a in names)}), never mixed with another; each is compared "
               f"with the numbers published for {md_text(agent, code=True)}.", ""]
    if evals.empty:
        md += ["No evaluations have been written yet.", ""]
    else:
        refs = published_for_arms(reference.load(), renamed)
        scores = seed_scores(evals)
        final = done_only(scores, runs)
        pairs = comparisons(final["agent"].unique(), renamed)
        keys = ["agent", "task", "seed"]
        partial = len(scores[keys].drop_duplicates()) - len(final[keys].drop_duplicates())

        curves = save(learning_curves_figure(scores, refs, style, per_seed), figures, "learning_curves")
        md += ["## Learning curves", "", image(curves, "learning curves"), "",
               f"One panel per task ({y_range}); lines are the mean over seeds; band: {band_name(band)}"
               + bandless_note([md_text(cell) for cell in bandless(scores, band)])
               + ("; thin lines are single seeds" if per_seed else "")
               + ". Beside each panel, published numbers up to our last step, one column per step they were "
               "published at: open markers with ± std error bars, coloured by agent and shaped by source (⚠ in the "
               "key where a source measured otherwise than we do), and a short line of each agent's colour for "
               "our mean at that step."
               + (f" The curves hold the evaluations so far of {partial} run{'s' if partial > 1 else ''} not done "
                  "(partial: listed under Runs), which no table below holds." if partial else ""), ""]
        if final.empty:
            md += ["No run is done yet, so there are no final tables: the curves show the evaluations so far.", ""]
        else:
            perf = performance_table(final, runs, refs)
            agg = aggregate_table(final, seed, reps)
            poi = improvement_table(final, pairs)
            by_task = pairs_table(final, pairs, seed, reps)
            written |= {"performance": perf, "aggregates": agg, "probability_of_improvement": poi, "pairs": by_task}
            md += performance_section(perf, protocol)
            md += aggregates_section(agg, poi, reps) + pairs_section(by_task)
            seed_lines, seed_tables = seedcount.report_section(final, pairs, seed, reps)
            md += seed_lines
            written |= seed_tables
        efficiency = save(sample_efficiency_figure(scores, seed, reps, style), figures, "sample_efficiency")
        md += ["### Sample efficiency", "", image(efficiency, "IQM against steps"), "",
               "IQM of return / 1000 at each step where all of an agent's tasks were evaluated; band: 95% "
               f"percentile interval of a stratified bootstrap ({reps:,} resamples), as in the aggregates.", ""]
        if not final.empty:
            profile = save(profile_figure(at_final(final), seed, reps, style), figures, "performance_profile")
            md += ["### Performance profile", "", image(profile, "performance profile"), "",
                   "Fraction of runs (averaged over tasks) whose final score exceeds τ; band: 95% percentile interval "
                   f"of a stratified bootstrap ({reps:,} resamples).", ""]
        tasks_with_alpha = train.dropna(subset=["alpha"])["task"].unique()
        temperature = (temperature_figure(train, style, action_dims(runs, tasks_with_alpha))
                       if not train.empty else None)
        if temperature:
            md += ["## SAC temperature and entropy", "",
                   image(save(temperature, figures, "temperature_entropy"), "alpha and entropy"), "",
                   "From training episodes; entropy in nats. A learned α is tuned toward the target entropy "
                   "−dim(A) (dashed)" + ("; `sac-fixed` and its variants keep α fixed and are shown for contrast"
                                         if (runs["base_agent"] == "sac-fixed").any() else "") + ".", ""]
        soft_agents = soft_critics(runs)
        evaluated = set(final["agent"])
        for (base, key, rest), members in sorted(swept.items(), key=lambda s: (s[0][0], s[0][1], natural(s[0][2]))):
            # Only members with evaluations stand on the axis (one just started has none yet, and a
            # foreign folder's may have been left out), and a sweep needs two of them.
            members = {agent: value for agent, value in members.items() if agent in evaluated}
            if len(members) < 2:
                continue
            fig, table = sensitivity(final, train, members, key, style, rest)
            name = f"sensitivity_{file_name(key)}" + (f"_at_{file_name(rest)}" if rest else "")
            written[name] = table
            values_text = ", ".join(f"{v:g}" for v in sorted(members.values()))
            learned = reference_for(key, rest)
            key_text, rest_text = md_text(key), md_text(rest)
            md += [f"## Sensitivity to {key_text}" + (f" at {rest_text}" if rest else ""), "",
                   image(save(fig, figures, name), f"sensitivity to {key_text}"), "",
                   f"{md_text(base, code=True)} at {len(members)} values of {key_text} ({values_text})"
                   + (f", each with {rest_text}: one slice of a grid, with no learned counterpart run at those "
                      "settings" if rest else "") + ". Each task is read at the furthest "
                   "step every member" + (f" and `{learned}`" if learned in set(scores["agent"]) else "") + " reached (in the panel's title), "
                   f"so both measures hold the same seeds. Solid: the seeds' evaluation there; dashed: each seed's mean "
                   f"over its last {LAST_EVALS} evaluations up to there. Band: {band_name(band)}."
                   + (" The horizontal lines and bands are learned-α `sac` by the same two measures; the dotted line "
                      "is the geometric mean over seeds of its α at the last training episode up to that step "
                      "(train.parquet), the shaded span the range over seeds. The lower row is each fixed α's "
                      "difference from `sac` at the final evaluation, with the paired interval of the table below."
                      if learned == "sac" else "")
                   + f" `tables/{name}.csv` has every point, by both measures.", "",
                   *sensitivity_rows(table, key)]
        over = overestimation_figure(scores, values, soft_agents, style)
        if over:
            missing = sorted(a for a in scores["agent"].unique() if a in soft_agents and a not in set(values["agent"]))
            soft_text = ("Soft critics (SAC; the top row): Q(s0, a0) at a sampled first action against the soft "
                         "return Σ γ^t r_t − α Σ_{t≥1} γ^t log π(a_t|s_t) of the stochastic policy, from the extra "
                         "episodes each evaluation plays (`value_episodes`). ") if not values.empty else ""
            plain_text = ("Plain critics (TD3, DDPG): Q(s0, π(s0)) against the discounted return of the deterministic "
                          "evaluation episodes. ") if not scores[~scores["agent"].isin(soft_agents)].empty else ""
            md += ["## Q estimates against measured returns", "",
                   image(save(over, figures, "overestimation"), "overestimation"), "",
                   "Each critic against the return it is trained to predict, measured by Monte Carlo on the policy it "
                   f"evaluates. {soft_text}{plain_text}Solid above dashed: the critic's estimate at the first state "
                   f"is above the return measured from that state. Band: {band_name(band)}.", ""]
            if missing:
                md += [f"No soft-return measurements for {', '.join(map(md_text, missing))} (results made before "
                       "`values.parquet`): their soft critics are not compared with a plain return.", ""]
    if not evals.empty:
        written["starts"] = starts_table(runs)
        md += compute_section(runs, evals, written["starts"])
    md += credits_section()
    for name, table in written.items():
        table.to_csv(tables / f"{name}.csv", index=False)
    md += ["Tables: " + ", ".join(f"[{name}.csv](tables/{name}.csv)" for name in written), ""]
    (folder / "report.md").write_text("\n".join(md))
