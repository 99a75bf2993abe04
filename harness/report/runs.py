"""The Runs section: how many runs there are in which state, cell by cell, which are not done, and
which agents were split into arms. Its table is every run's row."""

import pandas as pd

from harness import runstate
from harness.report.builtin import ordered
from harness.report.context import Context
from harness.report.markdown import md_table, md_text


def section(ctx: Context) -> list[str]:
    runs = ctx.runs
    # Read by the figures and the normalisation; config.json keeps them.
    ctx.tables["runs"] = runs.drop(columns=["soft_critic", "act_dim", "episode_steps", "return_scale"])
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
    for agent, (keys, names) in ctx.renamed.items():
        out += [f"{md_text(agent, code=True)} ran with other settings of {md_text(', '.join(keys))} in one folder "
                "than in another, for the same tasks and seeds: each setting is an agent of its own here "
                f"({', '.join(md_text(a, code=True) for a in names)}), never mixed with another; each is compared "
                f"with the numbers published for {md_text(agent, code=True)}.", ""]
    return out
