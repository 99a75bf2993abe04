"""Speed benchmarks (pytest-benchmark) and the `harness bench` measurement itself.

The suite runs with --benchmark-disable, so each benchmark runs once as a plain test; measure
with `pytest tests/test_bench.py --benchmark-enable` and compare within a group (same agent:
1 vs 5 seeds, fp32 vs bf16), never against an absolute time.
"""

import os
import time

import numpy as np
import pytest
import torch

from agents import AGENTS
from agents.lanes import lane_state
from agents.sac import SAC
from conftest import cli_main
from harness import bench
from harness.dmc import DmcEnv
from harness.precision import autocast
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
    replay = Replay(generators(lanes, "replay"), 2000, 24, 6, torch.device("cpu"), 1000, None)
    for t in range(2000):
        replay.add(obs=torch.randn(seeds, 24), action=torch.rand(seeds, 6) * 2 - 1, reward=torch.rand(seeds),
                   next_obs=torch.randn(seeds, 24), not_done=torch.ones(seeds),
                   last=torch.full((seeds,), t % 1000 == 999))
    cast = autocast(cfg, torch.device("cpu"))
    benchmark.group = f"update {agent}"

    def update():
        with cast:
            return a.update(replay.sample(256))

    critic = [lane_state(a.critic, k, seeds) for k in range(seeds)]
    metrics = benchmark(update)
    assert all(torch.isfinite(v).all() and v.shape == (seeds,) for v in metrics.values())
    for k in range(seeds):  # what was timed is a learning step of every seed
        after = lane_state(a.critic, k, seeds)
        assert all(not torch.equal(after[key], critic[k][key]) for key in after)


def test_env_step(benchmark):
    env = DmcEnv("walker-run", 0)
    env.reset()
    action = np.zeros(env.act_dim)
    benchmark.group = "environment"
    first = benchmark(env.step, action)
    twin = DmcEnv("walker-run", 0)
    twin.reset()
    assert np.array_equal(first.obs, twin.step(action).obs)  # a real, seeded simulation step
    assert first.obs.shape == (env.obs_dim,) and env.t == 1


@pytest.mark.slow
def test_bench_measures_our_loop(tmp_path, monkeypatch):
    calls = []
    update = SAC.update
    monkeypatch.setattr(SAC, "update", lambda self, batch: calls.append(1) or update(self, batch))
    seeds, steps = 2, 1000
    began = time.perf_counter()
    row = bench.ours("cartpole-swingup", seeds, steps, "fp32", tmp_path)  # bf16 takes ~40x longer without AMX
    elapsed = time.perf_counter() - began
    assert len(calls) == steps  # one update per timed step, none in the random-action episode before
    assert 0.0 < row["overhead"] < 1.0
    # The three figures describe the same timed episode: its seconds are steps / per-seed steps/s,
    # a share (1 - overhead) of them went to the updates, and update_ms divides that by the updates.
    loop_seconds = steps / (row["steps_per_s"] / seeds)
    assert row["update_ms"] == pytest.approx((1.0 - row["overhead"]) * loop_seconds / steps * 1e3, rel=1e-9)
    assert loop_seconds < elapsed


@pytest.mark.slow
@pytest.mark.parametrize("name", ["sb3", "sbx"])
def test_bench_measures_peer(name):
    pytest.importorskip({"sb3": "stable_baselines3", "sbx": "sbx"}[name])
    pytest.importorskip("shimmy")
    began = time.perf_counter()
    row = bench.peer(name, "cartpole-swingup", 1000)
    assert 0.0 < 1000 / row["steps_per_s"] < time.perf_counter() - began  # a stretch of the call itself


def test_measurements_run_pinned_to_one_core():
    core = max(os.sched_getaffinity(0))
    assert bench.measure(core, os.sched_getaffinity, 0) == {core}


def test_bench_ratios_are_against_each_peer_measured_in_the_same_run(monkeypatch):
    speeds = {"sb3": [80.0, 100.0], "sbx": [150.0, 170.0]}
    calls = []

    def fake(core, fn, *args):
        calls.append(fn)
        if fn is bench.peer:
            return {"steps_per_s": speeds[args[0]][sum(f is bench.peer for f in calls[:-1]) // 2]}
        task, seeds, steps, precision = args
        return {"steps_per_s": 90.0 * seeds * (2 if precision == "bf16" else 1), "update_ms": 1.0, "overhead": 0.1}

    monkeypatch.setattr(bench, "measure", fake)
    rows = {r["name"]: r for r in bench.run("cartpole-swingup", 1000, [1, 5], ["fp32", "bf16"], 2, lambda *_: None)}
    assert len(calls) == 2 * (2 + 4)  # two rounds, each: both peers, then 2 sizes x 2 precisions
    group = rows["harness sac, 5 seeds, bf16"]
    assert group["steps_per_s"] == 900.0 and group["seeds"] == 5
    assert group["x_sb3"] == pytest.approx(900.0 / 90.0) and group["x_sbx"] == pytest.approx(900.0 / 160.0)
    assert rows[bench.PEER_NAMES["sbx"]]["x_sbx"] == 1.0


@pytest.mark.parametrize("args, message", [
    (["--seeds", "x"], "--seeds must be comma-separated group sizes"),
    (["--seeds", "1,0"], "--seeds and --rounds must be positive"),
    (["--precision", "fp16"], "--precision takes fp32 and/or bf16, got fp16"),
    (["--steps", "1500"], "--steps must be a positive multiple of 1000"),
])
def test_bad_bench_arguments_are_one_line_errors(monkeypatch, capsys, args, message):
    assert cli_main(monkeypatch, "bench", *args) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
