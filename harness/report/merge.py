"""One or more results folders read as one set of runs: the runs and their rows, the agents split
into arms where two folders ran them differently, and the sweeps among the agents."""

import json
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from harness import runstate, store
from harness.errors import UserError
from harness.report.builtin import ordered
from harness.report.protocol import run_protocol
from harness.report.scores import RUN_KEYS

Arms = dict[str, tuple[list[str], list[str]]]  # agent -> (the keys its arms differ in, the arms' names)
Sweep = tuple[str, str, str]  # (base agent, swept key, the other keys' settings: '' for a one-key sweep)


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
                     # What `normalisation` anchors a task's scores by: its episode length, and the
                     # return scale its environment declared, as JSON text (absent before runs kept it).
                     "episode_steps": cfg.get("episode_steps"),
                     "return_scale": json.dumps(meta["return_scale"]) if meta.get("return_scale") else None,
                     "reason": st.get("reason", ""), "precision": cfg.get("precision", ""),
                     "device": meta.get("device", ""), "base_agent": meta.get("base_agent", agent),
                     # What the report needs of the agent and the task; runs made before config.json kept them
                     # lack them (see `overestimation.soft_critics` and `temperature.action_dims`).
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


def arms(runs: pd.DataFrame, directories: list[Path]) -> Arms:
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


def published_for_arms(refs: pd.DataFrame, renamed: Arms) -> pd.DataFrame:
    """Published numbers with each of an agent's arms (see `arms`) standing where the agent did: every
    arm is the published agent run one way or another, so each is held against the same numbers."""
    extra = [refs[refs["agent"] == agent].assign(agent=arm) for agent, (_, names) in renamed.items() for arm in names]
    return pd.concat([refs[~refs["agent"].isin(list(renamed))], *extra], ignore_index=True)


def merge(directories: list[Path],
          agents: list[str] | None = None) -> tuple[pd.DataFrame, dict[str, pd.DataFrame], Arms]:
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
