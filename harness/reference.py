"""Published returns shipped with the harness (harness/data/published_returns.csv), of DeepMind
Control tasks and of Gymnasium's MuJoCo tasks.

Each row is one number someone published: mean return across their seeds at some environment
step, with its source, licence, notes and protocol (`PROTOCOL`). `agent` maps their algorithm onto
ours (empty where no agent of ours matches, e.g. D4PG). A Gymnasium row's `task` is the environment
at the version it was measured on (`gym:Hopper-v3`); `for_tasks` holds it against our runs of any
version of that environment, and `protocol_differences` flags a version that is not ours.
"""

import re

from importlib import resources

import numpy as np
import pandas as pd

from harness.env import GYM_PREFIX

# How a row's number was measured, as its source says ("unknown" where it does not): an evaluation
# or a logged episode, the episodes per seed it averages, the evaluation policy, the action repeat,
# and whether steps count environment steps or agent decisions.
PROTOCOL = {"measure": "measure", "episodes": "episodes", "policy": "policy", "action_repeat": "action repeat",
            "step_unit": "steps"}
UNKNOWN = "unknown"
VERSION = re.compile(r"-v\d+$")


def family(task: str) -> str:
    """A task's name without its environment version: `gym:Hopper-v5` -> `gym:Hopper`; a DMC task's is itself."""
    return VERSION.sub("", task) if task.startswith(GYM_PREFIX) else task


def load() -> pd.DataFrame:
    """Rows mapped onto our agents, with `std` parsed from `std_or_ci` ("std=9.5" -> 9.5, else NaN)."""
    with resources.files("harness").joinpath("data/published_returns.csv").open() as f:
        df = pd.read_csv(f, keep_default_na=False, dtype=str)
    df = df[df["agent"] != ""]
    df = df[~republished(df)].copy()
    df["std"] = [float(s.removeprefix("std=")) if s.startswith("std=") else np.nan for s in df["std_or_ci"]]
    df["env_steps"] = df["env_steps"].astype(int)
    df["n_seeds"] = df["n_seeds"].astype(int)
    df["mean_return"] = df["mean_return"].astype(float)
    return df.reset_index(drop=True)


def republished(df: pd.DataFrame) -> pd.Series:
    """Rows of a source whose whole series for an (agent, task) repeats an earlier source's, row for row:
    one set of runs published twice (SimbaV2's SAC baseline on humanoid-walk is SimBa's runs) is one
    piece of evidence, neither plotted nor counted twice. Two sources that agree at a single step
    (TD-MPC2's and pytorch_sac's humanoid-walk at 100k) are not the same runs, and both stay."""
    keys = ["env_steps", "mean_return", "std_or_ci", "n_seeds"]
    seen: set[tuple] = set()
    dropped = pd.Series(False, index=df.index)
    for (agent, task, _), g in df.groupby(["agent", "task", "label"], sort=False):
        series = (agent, task, tuple(map(tuple, g[keys].to_numpy())))
        dropped[g.index] = series in seen
        seen.add(series)
    return dropped


def for_tasks(refs: pd.DataFrame, tasks) -> pd.DataFrame:
    """The rows held against our `tasks`, with `task` set to ours and `measured_on` to the row's own:
    a DMC task's rows by name, a Gymnasium task's those of its environment at every version."""
    parts = [refs[refs["task"].map(family) == family(task)].assign(measured_on=lambda d: d["task"], task=task)
             for task in sorted(set(tasks))]
    return pd.concat(parts, ignore_index=True) if parts else refs.assign(measured_on=refs["task"]).iloc[:0]


def protocol_differences(row: pd.Series | dict, ours: dict[str, str]) -> list[str]:
    """The protocol fields where a published row differs from ours or is not stated ('?'), e.g.
    ['measured on v3', 'logged episode', '1 episode', 'policy ?', 'action repeat ?']: what a reader must
    weigh before comparing the two numbers. The first is the environment's version, where the row
    was measured on another than the task it is held against (`for_tasks`)."""
    measured = row.get("measured_on", row["task"])
    out = [f"measured on {measured.rsplit('-', 1)[-1]}"] if measured != row["task"] else []
    for key, name in PROTOCOL.items():
        theirs = row[key]
        if theirs == UNKNOWN:
            out.append(f"{name} ?")
        elif theirs != ours.get(key, UNKNOWN):
            out.append({"measure": theirs, "episodes": f"{theirs} episode{'' if theirs == '1' else 's'}",
                        "policy": f"{theirs} policy", "action_repeat": f"action repeat {theirs}",
                        "step_unit": f"{theirs} steps"}[key])
    return out


def licenses() -> pd.DataFrame:
    """One row per source: its short label, full source string, licence and protocol, for the report's credits."""
    df = load()
    cols = ["label", "source", "license", *PROTOCOL]
    return df[cols].drop_duplicates().sort_values(["label", "source"]).reset_index(drop=True)
