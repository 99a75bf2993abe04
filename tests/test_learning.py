"""Each agent learns: cartpole-balance with 200-step episodes, a few thousand steps, two seeds.

An untrained deterministic policy scores about 130 of the maximum 200 here and uniform-random
actions about 95; a policy that balances scores near 200. The thresholds sit well above the
untrained score and were met with margin when set (SAC ~197 at 8k steps, TD3 and DDPG ~183
at 12k). Runs are deterministic for a given machine, so a failure means behaviour changed.
"""

import numpy as np
import pandas as pd
import pytest

from conftest import cli_main
from harness import seeding, store, suite
from harness.env import Env
from harness.loop import GroupSpec, train_group

SETTINGS = {"eval_every": 4000, "eval_episodes": 3, "episode_steps": 200, "init_steps": 1000,
            "hidden": 64, "batch_size": 128, "lr": 1e-3, "replay_size": 12_000, "precision": "fp32"}


@pytest.mark.slow
@pytest.mark.parametrize("agent, steps, threshold", [
    ("sac", 8000, 180.0), ("sac-fixed", 8000, 180.0), ("td3", 12000, 165.0), ("ddpg", 12000, 165.0),
])
def test_agent_learns_cartpole_balance(tmp_path, agent, steps, threshold):
    cfg = suite.load("smoke").config(agent, "cartpole-balance", {**SETTINGS, "steps": steps})
    train_group(GroupSpec("learn", agent, "cartpole-balance", [0, 1], cfg, tmp_path), lambda p: None)
    evals = store.load(tmp_path / "learn")
    per_seed = evals.groupby(["step", "seed"])["return"].mean().unstack()
    start, final = per_seed.loc[0].mean(), per_seed.loc[steps].mean()
    assert final >= threshold, f"{agent}: final mean return {final:.1f} < {threshold} (start {start:.1f})"
    assert final - start >= 30.0
    train = pd.concat([pd.read_parquet(p) for p in (tmp_path / "learn").rglob("train.parquet")])
    assert np.isfinite(train["critic_loss"].dropna()).all()


# How far above a random policy the smoke suite's sac must end, in return of the maximum 200. When
# set, on seeds 0 and 1: sac about 196 at the final evaluation, uniform-random actions about 113.
SMOKE_MARGIN = 50.0


def random_returns(task: str, seeds: list[int], cfg: dict, episodes: int = 10) -> np.ndarray:
    """Uniform-random actions' returns on each seed's evaluation environment, as evaluations draw it."""
    returns = []
    for seed in seeds:
        env = Env(task, seeding.env_random(seed, "eval_env"), cfg["episode_steps"], cfg["action_repeat"])
        actions = np.random.default_rng(seed)
        for _ in range(episodes):
            env.reset()
            total, done = 0.0, False
            while not done:
                step = env.step(actions.uniform(-1, 1, env.act_dim))
                total, done = total + step.reward, step.last
            returns.append(total)
    return np.array(returns)


@pytest.mark.slow
def test_the_smoke_suite_shows_sac_above_a_random_policy_in_its_report(tmp_path, monkeypatch):
    s = suite.load("smoke")
    [task] = s.tasks
    assert cli_main(monkeypatch, "run", "--suite", "smoke", "--out", str(tmp_path / "results")) == 0
    out = tmp_path / "report"
    assert cli_main(monkeypatch, "report", str(tmp_path / "results" / "smoke"), "--out", str(out), "--reps", "50") == 0
    perf = pd.read_csv(out / "tables" / "performance.csv")
    sac = perf[(perf["budget"] == "final") & (perf["agent"] == "sac") & (perf["task"] == task)].iloc[0]
    random = random_returns(task, list(range(s.seeds)), s.config("sac", task)).mean()
    assert sac["step"] == s.config("sac", task)["steps"]
    assert sac["mean"] >= random + SMOKE_MARGIN, f"sac {sac['mean']:.1f}, random {random:.1f}"
