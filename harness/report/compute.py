"""The Compute section: each cell's wall time and throughput, and every start of every run group
with its commit and machine."""

import json
from collections.abc import Iterable

import numpy as np
import pandas as pd

from harness.report.builtin import ordered
from harness.report.context import Context
from harness.report.markdown import fmt, md_table, md_text
from harness.report.scores import CELL_KEYS, RUN_KEYS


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


def lines(runs: pd.DataFrame, evals: pd.DataFrame, starts: pd.DataFrame) -> list[str]:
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


def section(ctx: Context) -> list[str]:
    if ctx.evals.empty:
        return []
    starts = starts_table(ctx.runs)
    ctx.tables["starts"] = starts
    return lines(ctx.runs, ctx.evals, starts)
