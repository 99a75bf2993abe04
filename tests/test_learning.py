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
from harness import store, suite
from harness.env import make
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


def random_policy_returns(task: str, seeds: list[int], episodes: int, episode_steps: int,
                          action_repeat: int = 1) -> float:
    """Mean return of uniform-random actions on the seeds' own evaluation streams (their initial states)."""
    returns = []
    for seed in seeds:
        env, actions = make(task, seed, "eval_env", episode_steps, action_repeat), np.random.default_rng(seed)
        for _ in range(episodes):
            env.reset()
            total, last = 0.0, False
            while not last:
                st = env.step(actions.uniform(-1, 1, env.act_dim))
                total, last = total + st.reward, st.last
            returns.append(total)
    return float(np.mean(returns))


@pytest.mark.slow
def test_the_smoke_suite_shows_sac_above_a_random_policy_in_its_report(tmp_path, monkeypatch):
    s = suite.load("smoke")
    [task] = s.tasks
    assert cli_main(monkeypatch, "run", "--suite", "smoke", "--out", str(tmp_path / "results")) == 0
    out = tmp_path / "report"
    assert cli_main(monkeypatch, "report", str(tmp_path / "results" / "smoke"), "--out", str(out), "--reps", "50") == 0
    perf = pd.read_csv(out / "tables" / "performance.csv")
    sac = perf[(perf["budget"] == "final") & (perf["agent"] == "sac") & (perf["task"] == task)].iloc[0]
    cfg = s.config("sac", task)
    random = random_policy_returns(task, list(range(s.seeds)), 10, cfg["episode_steps"], cfg["action_repeat"])
    assert sac["step"] == cfg["steps"]
    assert sac["mean"] >= random + SMOKE_MARGIN, f"sac {sac['mean']:.1f}, random {random:.1f}"


@pytest.mark.slow
@pytest.mark.long  # about 12 min a task on 2 idle cores (estimated): past what CI's test run can hold
@pytest.mark.parametrize("task, margin", [("gym:HalfCheetah-v5", 1000.0), ("gym:Hopper-v5", 300.0)])
def test_sac_learns_gymnasium_mujoco_above_a_random_policy(tmp_path, task, margin):
    # The SAC paper's settings but 30k steps, 5k of them random, and 5 evaluation episodes. When
    # written, HalfCheetah-v5's two seeds ended at a mean of 1634.6 against random's -294.4.
    steps, episodes = 30_000, 5
    cfg = suite.load("smoke").config("sac", task, {"steps": steps, "eval_every": steps, "eval_episodes": episodes,
                                                   "episode_steps": 1000, "init_steps": 5000, "hidden": 256,
                                                   "batch_size": 256, "replay_size": steps, "lr": 3e-4,
                                                   "value_episodes": 0, "record": False, "precision": "fp32"})
    train_group(GroupSpec("learn", "sac", task, [0, 1], cfg, tmp_path), lambda p: None)
    evals = store.load(tmp_path / "learn")
    final = evals.loc[evals["step"] == steps, "return"].mean()
    random = random_policy_returns(task, [0, 1], episodes, 1000)
    print(f"{task}: sac {final:.1f} at {steps} steps, random {random:.1f}")
    assert final >= random + margin, f"{task}: sac {final:.1f} at {steps} steps, random {random:.1f}"
