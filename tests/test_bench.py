"""Speed benchmarks (pytest-benchmark) and the `harness bench` measurement itself.

The suite runs with --benchmark-disable, so each benchmark runs once as a plain test; measure
with `pytest tests/test_bench.py --benchmark-enable` and compare within a group (same agent:
1 vs 5 seeds, fp32 vs bf16), never against an absolute time.
"""

import numpy as np
import pytest
import torch

from agents import AGENTS
from harness import bench
from harness.env import Env
from harness.loop import autocast
from harness.seeding import agent_streams, generators
from harness.replay import Replay


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
@pytest.mark.parametrize("seeds", [1, 5])
@pytest.mark.parametrize("agent", ["sac", "td3", "ddpg"])
def test_update(benchmark, agent, seeds, precision):
    cls, defaults = AGENTS[agent].cls, AGENTS[agent].defaults
    cfg = {**defaults, "precision": precision}
    lanes = list(range(seeds))
    a = cls(*agent_streams(lanes), 24, 6, cfg, torch.device("cpu"))  # walker-run's sizes
    replay = Replay(generators(lanes, "replay"), 2000, 24, 6, torch.device("cpu"), 1000)
    for t in range(2000):
        replay.add(obs=torch.randn(seeds, 24), action=torch.rand(seeds, 6) * 2 - 1, reward=torch.rand(seeds),
                   next_obs=torch.randn(seeds, 24), not_done=torch.ones(seeds),
                   last=torch.full((seeds,), t % 1000 == 999))
    cast = autocast(cfg, torch.device("cpu"))
    benchmark.group = f"update {agent}"

    def update():
        with cast:
            return a.update(replay.sample(256))

    metrics = benchmark(update)
    assert all(torch.isfinite(v).all() and v.shape == (seeds,) for v in metrics.values())


def test_env_step(benchmark):
    env = Env("walker-run", 0)
    env.reset()
    action = np.zeros(env.act_dim)
    benchmark.group = "environment"
    step = benchmark(env.step, action)
    assert step.obs.shape == (env.obs_dim,)


def test_bench_measures_our_loop(tmp_path):
    row = bench.ours("cartpole-swingup", 2, 1000, "bf16", tmp_path)
    assert row["steps_per_s"] > 0 and row["update_ms"] > 0
    assert 0.0 < row["overhead"] < 1.0


def test_bench_measures_stable_baselines3():
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("shimmy")
    assert bench.sb3("cartpole-swingup", 1000) > 0
