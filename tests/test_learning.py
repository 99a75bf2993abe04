"""Each agent learns: the smoke suite (cartpole-balance, 200-step episodes, 8,000 steps, two seeds)
run and reported through the command line once, each agent's final return held against uniform-random
actions on the same evaluation seeds; and sac on two of Gymnasium's MuJoCo tasks.

A policy that balances scores near the maximum 200; random actions about 114. Runs are deterministic
for a given machine, so a failure means behaviour changed.
"""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from conftest import cli_main
from harness import store, suite
from harness.env import make

# How far above a random policy every agent of the smoke suite must end, in return of the maximum
# 200. When set, on seeds 0 and 1: sac 195.9, sac-fixed 191.3, ddpg 192.5, td3 182.7 at the final
# evaluation, uniform-random actions 114.2.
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


@pytest.fixture(scope="module")
def smoke(tmp_path_factory) -> tuple[Path, pd.DataFrame]:
    """The smoke suite run by `harness run` and reported by `harness report`, once for the tests below:
    its results folder and the report's performance table."""
    root = tmp_path_factory.mktemp("smoke")
    with pytest.MonkeyPatch.context() as mp:
        assert cli_main(mp, "run", "--suite", "smoke", "--out", str(root / "results")) == 0
        assert cli_main(mp, "report", str(root / "results" / "smoke"), "--out", str(root / "report"), "--reps", "50") == 0
    return root / "results" / "smoke", pd.read_csv(root / "report" / "tables" / "performance.csv")


@pytest.mark.slow
@pytest.mark.parametrize("agent", ["sac", "sac-fixed", "td3", "ddpg"])
def test_every_agent_of_the_smoke_suite_ends_above_a_random_policy_in_its_report(smoke, agent):
    _, perf = smoke
    s = suite.load("smoke")
    [task] = s.tasks
    row = perf[(perf["budget"] == "final") & (perf["agent"] == agent) & (perf["task"] == task)].iloc[0]
    cfg = s.config(agent, task)
    random = random_policy_returns(task, list(range(s.seeds)), 10, cfg["episode_steps"], cfg["action_repeat"])
    assert row["step"] == cfg["steps"]
    assert row["mean"] >= random + SMOKE_MARGIN, f"{agent} {row['mean']:.1f}, random {random:.1f}"


@pytest.mark.slow
def test_the_smoke_suite_trains_on_finite_losses(smoke):
    train = store.load(smoke[0], "train")
    assert set(train["agent"]) == {"sac", "sac-fixed", "td3", "ddpg"}
    assert np.isfinite(train["critic_loss"].dropna()).all() and train["critic_loss"].notna().any()


# sac on two of Gymnasium's MuJoCo tasks through `harness run` and `harness report`: the SAC paper's
# settings but networks of 128 units and batches of 128 (a quarter of its cost per update, so that both
# tasks, one per core, fit the test run), 30k steps of which 5k random, 2 seeds, 5 evaluation episodes.
GYM_STEPS, GYM_EPISODES = 30_000, 5
GYM_SETTINGS = {"eval_every": GYM_STEPS, "eval_episodes": GYM_EPISODES, "episode_steps": 1000, "init_steps": 5000,
                "hidden": 128, "batch_size": 128, "replay_size": GYM_STEPS, "lr": 3e-4, "value_episodes": 0,
                "record": "false", "precision": '"fp32"'}
# How far above uniform-random actions each task's mean final return must be. When set, this test's run
# ended at: HalfCheetah-v5 seeds 0 and 1 1454.8 and 1772.1 (mean 1613.4) against random's -294.4; Hopper-v5
# 239.1 and 370.9 (mean 305.0) against random's 23.7; 15 min beside two niced training processes.
GYM_MARGINS = {"gym:HalfCheetah-v5": 800.0, "gym:Hopper-v5": 150.0}


@pytest.mark.slow
def test_sac_learns_gymnasium_mujoco_above_a_random_policy_in_its_report(tmp_path, monkeypatch):
    sets = [arg for key, value in GYM_SETTINGS.items() for arg in ("--set", f"{key}={value}")]
    assert cli_main(monkeypatch, "run", "--suite", "smoke", "--agents", "sac", "--tasks", ",".join(GYM_MARGINS),
                    "--seeds", "2", "--steps", str(GYM_STEPS), *sets, "--workers", "2",
                    "--out", str(tmp_path / "results")) == 0
    out = tmp_path / "report"
    assert cli_main(monkeypatch, "report", str(tmp_path / "results" / "smoke"), "--out", str(out), "--reps", "50") == 0
    perf = pd.read_csv(out / "tables" / "performance.csv")
    for task, margin in GYM_MARGINS.items():
        row = perf[(perf["budget"] == "final") & (perf["agent"] == "sac") & (perf["task"] == task)].iloc[0]
        random = random_policy_returns(task, [0, 1], GYM_EPISODES, 1000)
        print(f"{task}: sac {row['mean']:.1f} at {row['step']} steps, random {random:.1f}")
        assert row["step"] == GYM_STEPS
        assert row["mean"] >= random + margin, f"{task}: sac {row['mean']:.1f}, random {random:.1f}"
    assert "D4RL random" in (out / "report.md").read_text()  # both tasks scored by their published anchors
