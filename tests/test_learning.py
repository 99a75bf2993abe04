"""Each agent learns: cartpole-balance with 200-step episodes, a few thousand steps, two seeds.

An untrained deterministic policy scores about 130 of the maximum 200 here and uniform-random
actions about 95; a policy that balances scores near 200. The thresholds sit well above the
untrained score and were met with margin when set (SAC ~197 at 8k steps, TD3 and DDPG ~183
at 12k). Runs are deterministic for a given machine, so a failure means behaviour changed.
"""

import numpy as np
import pandas as pd
import pytest

from harness import store, suite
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
