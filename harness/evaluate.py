"""`harness evaluate`: episodes of saved policies played again after training, with no training.

Each policy plays its deterministic action (the action evaluations score) on its run's own
evaluation stream (`eval_env`), from where the run's evaluation at the policy's step began: the
earlier evaluations' initial states are drawn and passed over first, so the first
`eval_episodes` episodes start from the states that evaluation scored, and later ones from the
states the run would have drawn next. With the same arithmetic (CPU kind, library versions,
precision) a policy then scores those episodes exactly as its run did; `scored_return` holds
the run's own return of each such episode, to compare.
"""

from pathlib import Path

import numpy as np

from agents import AgentSpec
from harness import policy, precision, scoring, seeding, store
from harness.env import make
from harness.errors import UserError, unknown


def select(directory: Path, agents: list[str] | None, tasks: list[str] | None,
           seeds: list[int] | None) -> tuple[list[Path], int]:
    """The runs under `directory` with a saved policy that pass the filters, and how many others pass
    them without one; a UserError where a filter names what the folder lacks, or nothing is left."""
    runs = store.run_dirs(directory)
    ids = [store.run_id(run) for run in runs]
    for kind, wanted, present in (("agent", agents, {a for a, _, _ in ids}), ("task", tasks, {t for _, t, _ in ids}),
                                  ("seed", seeds, {s for _, _, s in ids})):
        for name in wanted or []:
            if name not in present:
                raise unknown(kind, str(name), [str(p) for p in sorted(present)])
    chosen = [run for run, (a, t, s) in zip(runs, ids)
              if (agents is None or a in agents) and (tasks is None or t in tasks) and (seeds is None or s in seeds)]
    with_policy = [run for run in chosen if store.policy_steps(run)]
    if not with_policy:
        raise UserError(f"no saved policy under {directory} among {len(chosen)} run(s) chosen")
    return with_policy, len(chosen) - len(with_policy)


def evaluate_run(run: Path, episodes: int | None, scored: dict, code: dict[str, AgentSpec] | None = None) -> list[dict]:
    """`episodes` (default: the run's `eval_episodes`) episodes of `run`'s latest policy, as rows of
    store.POLICY_EVAL_SCHEMA; `scored` maps (agent, task, seed, step, episode) to the run's own return;
    an outside agent's class from `code` (`policy.agent_of`)."""
    meta = store.read_config(run)
    if meta is None:
        raise UserError(f"{run} has a policy but no config.json to check it against")
    agent, step = policy.load(run, code=code)
    cfg = meta["config"]
    n = cfg["eval_episodes"] if episodes is None else episodes
    env = make(meta["task"], meta["seed"], "eval_env", cfg["episode_steps"], cfg["action_repeat"])
    for _ in range(scoring.evaluations_before(cfg, step) * cfg["eval_episodes"]):
        env.reset()
    cast = precision.autocast({"precision": cfg.get("precision", "fp32")}, agent.device)  # fp32 before the key
    result = scoring.evaluate(agent, [env], n, cfg["gamma"], cast)[0]
    # The initial states are the run's only where it drew them from the streams this harness draws.
    same_streams = str(meta.get("protocol", {}).get("random_streams", "")).startswith(f"{seeding.SCHEME}:")
    critic = policy.critic_saved(run, step)
    key = (meta["agent"], meta["task"], meta["seed"], step)
    return [{"agent": meta["agent"], "task": meta["task"], "seed": meta["seed"], "step": step, "episode": ep,
             "return": float(result[ep, 0]), "discounted_return": float(result[ep, 1]),
             "q_initial": float(result[ep, 2]) if critic else None,
             "scored_return": scored.get((*key, ep)) if same_streams else None} for ep in range(n)]


def evaluate_folder(directory: Path, episodes: int | None, agents: list[str] | None = None,
                    tasks: list[str] | None = None, seeds: list[int] | None = None,
                    code: dict[str, AgentSpec] | None = None) -> tuple[list[dict], int]:
    """Rows of every chosen run's policy (`evaluate_run`), and how many chosen runs have no policy."""
    runs, without = select(directory, agents, tasks, seeds)
    evals = store.load(directory, "evals")
    keys = zip(evals["agent"], evals["task"], evals["seed"], evals["step"], evals["episode"])
    scored = dict(zip(keys, evals["return"].astype(float)))
    rows = [row for run in runs for row in evaluate_run(run, episodes, scored, code)]
    return rows, without


def summary(rows: list[dict]) -> list[dict]:
    """Per policy: its step, episodes, mean return, and how its episodes the run also played compare."""
    out = {}
    for r in rows:
        out.setdefault((r["agent"], r["task"], r["seed"], r["step"]), []).append(r)
    table = []
    for (agent, task, seed, step), group in out.items():
        pairs = [(r["return"], r["scored_return"]) for r in group if r["scored_return"] is not None]
        gap = max((abs(a - b) for a, b in pairs), default=None)
        table.append({"agent": agent, "task": task, "seed": seed, "step": step, "episodes": len(group),
                      "mean": float(np.mean([r["return"] for r in group])), "compared": len(pairs), "gap": gap})
    return table
