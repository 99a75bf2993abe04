"""`harness report` on a small synthetic results folder whose numbers are known in advance."""

import statistics
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from conftest import harness_cmd
from harness import report, runstate, store
from harness.cli import app

SUITE = "synth"
STEPS = list(range(0, 500_001, 50_000))
BASE = {("sac", "cartpole-swingup"): 300.0, ("sac", "reacher-easy"): 200.0,
        ("td3", "cartpole-swingup"): 100.0, ("td3", "reacher-easy"): 50.0}
OFFSET = [0.0, 10.0, 20.0, 100.0]  # per seed; seed 3 is the outlier the IQM drops


def episode_return(agent: str, task: str, seed: int, step: int, episode: int) -> float:
    """Two episodes per evaluation returning +0 and +1, so a seed's score is base + step/1000 + offset + 0.5."""
    return BASE[agent, task] + step / 1000 + OFFSET[seed] + episode


def make_suite(root: Path) -> Path:
    """sac and td3 on two tasks, 4 seeds; td3/reacher-easy seed 3 is still running at 300k,
    td3/cartpole-swingup seed 3 has not started, and sac/reacher-easy trained as two groups."""
    for (agent, task) in BASE:
        for seed in range(4):
            run = store.run_dir(root, SUITE, agent, task, seed)
            meta = {"agent": agent, "task": task, "seed": seed, "config": {"steps": 500_000, "gamma": 0.99}}
            if (agent, task) == ("sac", "reacher-easy"):
                meta["group_seeds"] = [0, 1] if seed < 2 else [2, 3]
            store.write_json(run / "config.json", meta)
            if (agent, task, seed) == ("td3", "cartpole-swingup", 3):
                runstate.write(run, "pending", 0)
                continue
            last = 300_000 if (agent, task, seed) == ("td3", "reacher-easy", 3) else 500_000
            evals = [{"agent": agent, "task": task, "seed": seed, "step": step, "episode": ep,
                      "return": episode_return(agent, task, seed, step, ep),
                      "discounted_return": episode_return(agent, task, seed, step, ep) / 10,
                      "q_initial": episode_return(agent, task, seed, step, ep) / 8, "wall_time_s": step / 1e4}
                     for step in STEPS if step <= last for ep in range(2)]
            train = [{"agent": agent, "task": task, "seed": seed, "step": step, "episode": i, "return": 1.0,
                      "length": 1000, "alpha": 0.5 * 0.99 ** i if agent == "sac" else None,
                      "entropy": 1.0 - i / 100 if agent == "sac" else None, "steps_per_s": 100.0}
                     for i, step in enumerate(range(1000, last + 1, 5000))]
            store.write_rows(run / "evals.parquet", evals, store.EVAL_SCHEMA)
            store.write_rows(run / "train.parquet", train, store.TRAIN_SCHEMA)
            runstate.write(run, "running" if last < 500_000 else "done", last)
    return root / SUITE


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    return make_suite(tmp_path_factory.mktemp("results"))


@pytest.fixture(scope="module")
def made(suite, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    return out, report.write_report(suite, out, reps=200)


def cell(perf: pd.DataFrame, budget: str, agent: str, task: str) -> pd.Series:
    rows = perf[(perf["budget"] == budget) & (perf["agent"] == agent) & (perf["task"] == task)]
    assert len(rows) == 1
    return rows.iloc[0]


def test_final_table_matches_hand_computed_values(made):
    out, _ = made
    perf = pd.read_csv(out / "tables" / "performance.csv", keep_default_na=False, na_values=[""])
    c = cell(perf, "final", "sac", "cartpole-swingup")
    seeds = [800.5, 810.5, 820.5, 900.5]  # 300 + 500 + offset + 0.5
    assert (c["n_seeds"], c["step"], c["planned_steps"]) == (4, 500_000, 500_000)
    assert c["mean"] == pytest.approx(833.0)
    assert c["std"] == pytest.approx(statistics.stdev(seeds))
    assert c["median"] == pytest.approx(815.5)
    assert c["iqm"] == pytest.approx(815.5)  # the middle two of four
    # The running seed stopped at 300k: three seeds at the final step, all four at 100k.
    assert cell(perf, "final", "td3", "reacher-easy")["n_seeds"] == 3
    assert cell(perf, "final", "td3", "reacher-easy")["mean"] == pytest.approx(560.5)
    assert cell(perf, "100k", "td3", "reacher-easy")["n_seeds"] == 4
    assert cell(perf, "100k", "td3", "reacher-easy")["mean"] == pytest.approx(50 + 100 + 32.5 + 0.5)
    assert cell(perf, "final", "td3", "cartpole-swingup")["n_seeds"] == 3  # seed 3 is pending
    # Nothing reached 1M, and the 500k rows are exactly the final ones: one table for both.
    assert set(perf["budget"]) == {"final", "100k"}


def test_published_numbers_sit_beside_ours_at_the_same_step(made):
    out, _ = made
    perf = pd.read_csv(out / "tables" / "performance.csv", keep_default_na=False)
    ours = [400.5, 410.5, 420.5, 500.5]  # sac/cartpole-swingup at 100k: 300 + 100 + offset + 0.5
    z = (statistics.mean(ours) - 835.0) / np.sqrt(statistics.variance(ours) / 4 + 9.5**2 / 3)
    published = cell(perf, "100k", "sac", "cartpole-swingup")["published"].split("; ")
    assert f"TD-MPC2 repo: 835.0 ± 9.5 (n=3), z {z:+.1f}" in published
    assert "pytorch_sac: 828.9 (n=1)" in published  # 1 seed: no z
    assert "SpinningUp (LQNew)" in cell(perf, "100k", "td3", "cartpole-swingup")["published"]
    assert cell(perf, "final", "sac", "reacher-easy")["published"] == ""  # no reference for reacher-easy


def test_at_budget_reads_the_last_evaluation_before_it_from_seeds_that_got_there():
    scores = pd.DataFrame({"agent": "a", "task": "t", "seed": [0, 0, 0, 1, 1],
                           "step": [0, 60_000, 120_000, 0, 60_000], "return": [1.0, 2.0, 3.0, 10.0, 20.0]})
    vals = report.at_budget(scores, 100_000)
    assert vals[["seed", "step", "return"]].values.tolist() == [[0, 60_000, 2.0]]


def test_aggregates_match_hand_computed_values(made):
    out, _ = made
    agg = pd.read_csv(out / "tables" / "aggregates.csv")
    sac = agg[(agg["budget"] == "final") & (agg["agent"] == "sac")].set_index("metric")
    # sac's eight final scores / 1000: cartpole .8005 .8105 .8205 .9005, reacher .7005 .7105 .7205 .8005.
    # IQM drops the two lowest and two highest: mean(.7205, .8005, .8005, .8105).
    assert sac.at["IQM", "value"] == pytest.approx((0.7205 + 0.8005 + 0.8005 + 0.8105) / 4)
    assert sac.at["mean", "value"] == pytest.approx((833.0 + 733.0) / 2 / 1000)
    # rliable's median across tasks is of per-task means (0.833 and 0.733), not of the pooled runs (0.8005).
    assert sac.at["median", "value"] == pytest.approx((0.833 + 0.733) / 2)
    assert sac.at["optimality gap", "value"] == pytest.approx(1 - (833.0 + 733.0) / 2 / 1000)
    assert (sac["ci_low"] <= sac["value"] + 1e-12).all() and (sac["value"] <= sac["ci_high"] + 1e-12).all()
    assert set(sac["n_tasks"]) == {2} and set(sac["n_runs"]) == {8}
    poi = pd.read_csv(out / "tables" / "probability_of_improvement.csv")
    final = poi[poi["budget"] == "final"].iloc[0]
    assert (final["other"], final["probability"], final["ci_low"], final["ci_high"]) == ("td3", 1.0, 1.0, 1.0)


def test_aggregates_are_deterministic_under_a_seed(suite):
    scores = report.seed_scores(store.load(suite, "evals"))
    a, b = report.aggregate_table(scores, 5, 200), report.aggregate_table(scores, 5, 200)
    pd.testing.assert_frame_equal(a, b)
    assert not a["ci_low"].equals(report.aggregate_table(scores, 6, 200)["ci_low"])


BAND_SEEDS = pd.DataFrame({"step": [0, 0, 0], "return": [1.0, 2.0, 6.0]})  # mean 3, sample std sqrt(7)


@pytest.mark.parametrize("band, half", [
    ("std", np.sqrt(7)),
    ("ci", 4.302652729749464 * np.sqrt(7) / np.sqrt(3)),  # t(0.975, 2 degrees of freedom), from a t table
    ("none", 0.0),
])
def test_bands_around_the_mean(band, half):
    c = report.curve(BAND_SEEDS, "return", band).iloc[0]
    assert (c["mean"], c["lo"], c["hi"]) == pytest.approx((3.0, 3.0 - half, 3.0 + half))


def test_minmax_band_is_the_seeds_range():
    c = report.curve(BAND_SEEDS, "return", "minmax").iloc[0]
    assert (c["lo"], c["hi"]) == (1.0, 6.0)


def test_the_t_interval_covers_at_about_the_nominal_rate_with_5_seeds():
    """Where the percentile bootstrap of the mean undercovers with 5 seeds (about 0.83 here), t holds 0.95."""
    rng = np.random.default_rng(0)
    trials = 2000
    draws = rng.normal(10.0, 3.0, size=(trials, 5))
    covered = 0
    for x in draws:
        c = report.curve(pd.DataFrame({"step": 0, "return": x}), "return", "ci").iloc[0]
        covered += c["lo"] <= 10.0 <= c["hi"]
    assert 0.93 <= covered / trials <= 0.97


def test_figures_are_written_and_linked(made):
    out, path = made
    text = path.read_text()
    for name in ("learning_curves", "sample_efficiency", "performance_profile", "temperature_entropy",
                 "overestimation"):
        for ext in ("png", "svg"):
            assert (out / "figures" / f"{name}.{ext}").stat().st_size > 5_000
        assert f"(figures/{name}.png)" in text and f"(figures/{name}.svg)" in text


def test_report_says_which_runs_are_unfinished(made):
    _, path = made
    text = path.read_text()
    # status.json says running, but no live process holds its lock: the report, like `status`,
    # shows it as interrupted
    assert "16 runs: 1 pending, 1 interrupted, 14 done." in text
    assert "| td3 | reacher-easy | 3 | interrupted | 300,000 / 500,000 |" in text
    assert "| td3 | cartpole-swingup | 3 | pending | 0 / 500,000 |" in text
    assert "| sac | cartpole-swingup | 4 | 500,000 / 500,000 |" in text  # the seeds column


def test_compute_table_gives_each_groups_wall_time_and_throughput(made):
    # wall_time_s = step / 1e4, so a group that reached 500k took 50 s; seeds' steps add up.
    text = made[1].read_text()
    assert "| sac | cartpole-swingup | 4 | 500,000 | 0.01 | 40000 |" in text
    assert "| td3 | reacher-easy | 4 | 300,000 | 0.01 | 36000 |" in text
    assert "| td3 | cartpole-swingup | 3 | 500,000 | 0.01 | 30000 |" in text  # seed 3 never started
    assert "| sac | reacher-easy | 4 | 500,000 | 0.03 | 20000 |" in text  # two groups of 50 s each


def test_cli_report_defaults_to_reports_suite(suite, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["report", str(suite), "--reps", "50", "--band", "std", "--per-seed"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "reports" / SUITE / "report.md").is_file()


def test_cli_report_on_a_folder_without_runs_exits_2(tmp_path):
    result = subprocess.run(harness_cmd("report", str(tmp_path)), capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert result.stderr.strip().startswith("harness: error: no runs under")
    assert len(result.stderr.strip().splitlines()) == 1


def test_the_same_runs_published_twice_count_once():
    refs = report.reference.load()
    walk = refs[(refs["agent"] == "sac") & (refs["task"] == "humanoid-walk") & (refs["env_steps"] == 500_000)]
    assert list(walk["mean_return"]).count(185.1) == 1  # SimBa's runs, also shipped as SimbaV2's baseline
    assert "SimBa repo" in set(walk["label"])
    keys = ["agent", "task", "env_steps", "mean_return", "std_or_ci", "n_seeds"]
    assert not refs.duplicated(subset=keys).any()
