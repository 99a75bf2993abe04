"""Seeds' scores and where they are read: at each cell's final evaluation, at a budget, where two
agents both stood.

A seed's score at a step is the mean of its evaluation episodes there (`seed_scores`); across
tasks it is taken as each task's normalised score (`task_scores`, `normalisation`). Budgets are read at the last evaluation at or
before the budget, from seeds whose runs got that far; "final" is each (agent, task)'s furthest
evaluation.
"""

import zlib

import numpy as np
import pandas as pd

from harness.report.normalisation import Normalisation

BUDGETS = {"100k": 100_000, "200k": 200_000, "500k": 500_000, "1M": 1_000_000}
RUN_KEYS = ["agent", "task", "seed"]
CELL_KEYS = ["agent", "task"]
SCORED = ("return", "discounted_return", "q_initial")  # what evals.parquet measures per episode


def rng_for(seed: int, purpose: str) -> np.random.Generator:
    """An independent generator per computation, so one option (e.g. --band) never shifts another's draws."""
    return np.random.default_rng([seed, zlib.crc32(purpose.encode())])


def seed_scores(episodes: pd.DataFrame, columns: tuple[str, ...] = SCORED) -> pd.DataFrame:
    """Per (agent, task, seed, step): the mean of `columns` over the episodes one evaluation played
    (evals.parquet's; values.parquet's extra episodes likewise, with their own columns)."""
    out = episodes.groupby(RUN_KEYS + ["step"], as_index=False)[list(columns)].mean()
    return out.sort_values(RUN_KEYS + ["step"]).reset_index(drop=True)


def task_scores(values: pd.DataFrame, agent: str, norm: Normalisation) -> dict[str, np.ndarray]:
    """One agent's run scores per task with anchors, normalised, in the order of the tasks' names:
    what everything across tasks takes (the aggregates, the sample efficiency curve, the profile)."""
    d = values[(values["agent"] == agent) & values["task"].isin(list(norm.anchors))]
    return {t: norm.scores(t, g["return"].to_numpy()) for t, g in d.groupby("task")}


def task_returns(values: pd.DataFrame, agent: str) -> dict[str, np.ndarray]:
    """One agent's run returns per task, for what compares runs within each task and needs no anchors."""
    d = values[values["agent"] == agent]
    return {t: g["return"].to_numpy() for t, g in d.groupby("task")}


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
