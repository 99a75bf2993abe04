"""How many seeds: Welch's power against a simulation and a textbook table, the half-widths against
scipy's t, the bootstrap interval's coverage, and `harness seeds` on a small synthetic folder."""

from pathlib import Path

import numpy as np
import pytest
from scipy.stats import t, ttest_1samp, ttest_ind

from conftest import cli_main
from harness import seedcount, stats, store

TASK = "cartpole-swingup"
# Per-seed scores; each seed's two evaluation episodes score this -1 and +1.
FINAL = {"sac": [300.0, 320.0, 280.0, 350.0, 310.0], "td3": [250.0, 200.0, 270.0, 230.0, 260.0], "ddpg": [100.0]}


def simulated_power(delta: float, std_a: float, std_b: float, n: int, studies: int, rng: np.random.Generator) -> float:
    a = rng.normal(delta, std_a, (studies, n))
    b = rng.normal(0.0, std_b, (studies, n))
    return float((ttest_ind(a, b, axis=1, equal_var=False).pvalue < 0.05).mean())


@pytest.mark.parametrize("delta, std_a, std_b, n", [(1.5, 1.0, 2.0, 8), (89.0, 60.0, 80.0, 12), (1.0, 1.0, 1.0, 17)])
def test_welch_power_matches_a_simulation_of_welchs_test(delta, std_a, std_b, n):
    mc = simulated_power(delta, std_a, std_b, n, 40_000, np.random.default_rng(1))  # its standard error is 0.0025
    assert seedcount.welch_power(delta, std_a, std_b, n) == pytest.approx(mc, abs=0.01)


def test_welch_power_overstates_the_power_at_3_seeds_as_its_docstring_says():
    mc = simulated_power(1.0, 1.0, 1.0, 3, 40_000, np.random.default_rng(2))
    assert mc == pytest.approx(0.12, abs=0.01) and seedcount.welch_power(1.0, 1.0, 1.0, 3) == pytest.approx(0.16, abs=0.005)


def test_seeds_needed_agrees_with_cohens_table_for_equal_spreads():
    # Cohen (1988), Table 2.4.1: two-sided alpha 0.05, power 0.80, n per group for d = 1.0, 0.8, 0.5.
    assert [int(seedcount.seeds_needed(d, 1.0, 1.0)) for d in (1.0, 0.8, 0.5)] == [17, 26, 64]


@pytest.mark.parametrize("delta, std_a, std_b", [(1.0, 1.0, 1.0), (89.2, 61.6, 81.0), (52.5, 86.3, 63.9), (3.0, 1.0, 0.0),
                                                 (0.1, 1.0, 2.0), (400.0, 10.0, 5.0)])
def test_seeds_needed_is_the_fewest_that_reach_80_percent(delta, std_a, std_b):
    n = int(seedcount.seeds_needed(delta, std_a, std_b))
    assert n >= 2 and seedcount.welch_power(delta, std_a, std_b, n) >= 0.8
    assert n == 2 or seedcount.welch_power(delta, std_a, std_b, n - 1) < 0.8


def test_without_spread_two_seeds_are_enough():
    assert int(seedcount.seeds_needed(5.0, 0.0, 0.0)) == 2 and seedcount.welch_power(5.0, 0.0, 0.0, 2) == 1.0


def test_seeds_needed_takes_arrays_of_stds():
    stds = np.array([0.5, 1.0, 2.0])
    assert list(seedcount.seeds_needed(1.0, stds, stds)) == [int(seedcount.seeds_needed(1.0, s, s)) for s in stds]


@pytest.mark.parametrize("n", seedcount.SEED_COUNTS)
def test_half_width_is_scipys_t_interval(n):
    x = np.random.default_rng(n).normal(300.0, 80.0, n)
    ci = ttest_1samp(x, 0.0).confidence_interval(0.95)
    assert seedcount.half_width(np.std(x, ddof=1), n) == pytest.approx((ci.high - ci.low) / 2, rel=1e-12)
    assert seedcount.half_width(10.0, n) == pytest.approx(t.ppf(0.975, n - 1) * 10.0 / np.sqrt(n), rel=1e-12)


def test_the_seed_interval_is_the_bootstrap_of_the_stds_and_repeats_under_a_seed():
    a, b = np.array(FINAL["sac"]), np.array(FINAL["td3"])
    lo, hi = seedcount.seeds_interval(a, b, 60.0, np.random.default_rng(7), 500)
    ra, rb = stats.stratified_resample([a, b], np.random.default_rng(7), 500)
    needed = seedcount.seeds_needed(60.0, ra.std(axis=-1, ddof=1), rb.std(axis=-1, ddof=1))
    assert (lo, hi) == tuple(np.percentile(needed, [2.5, 97.5]))
    assert (lo, hi) == seedcount.seeds_interval(a, b, 60.0, np.random.default_rng(7), 500)


def test_the_seed_interval_from_5_seeds_covers_about_2_times_in_3_and_misses_low():
    """What the output says of the interval: nominally 95%, it holds the count that the true stds need
    about 2 times in 3 (0.72 in these 300 simulated 5-seed studies), and where it misses, it is below."""
    rng = np.random.default_rng(3)
    delta, std_a, std_b = 89.0, 60.0, 80.0
    true = int(seedcount.seeds_needed(delta, std_a, std_b))
    below = above = 0
    for _ in range(300):
        lo, hi = seedcount.seeds_interval(rng.normal(0, std_a, 5), rng.normal(0, std_b, 5), delta, rng, 300)
        below, above = below + (hi < true), above + (lo > true)
    assert 0.55 <= 1 - (below + above) / 300 <= 0.8 and above <= 3


def write_folder(root: Path, final: dict[str, list[float]] = FINAL) -> Path:
    for agent, scores in final.items():
        for seed, score in enumerate(scores):
            rows = [{"agent": agent, "task": TASK, "seed": seed, "step": step, "episode": ep,
                     "return": (score if step == 1000 else 0.0) + (2 * ep - 1), "discounted_return": 0.0,
                     "q_initial": 0.0, "wall_time_s": 0.0} for step in (0, 1000) for ep in range(2)]
            store.write_rows(store.run_dir(root, "synth", agent, TASK, seed) / "evals.parquet", rows, store.EVAL_SCHEMA)
    return root / "synth"


def test_cli_prints_the_half_widths_and_the_seeds_needed(tmp_path, monkeypatch, capsys):
    folder = write_folder(tmp_path)
    assert cli_main(monkeypatch, "seeds", str(folder), "--a", "sac", "--b", "td3") == 0
    out = capsys.readouterr().out
    sac, td3 = np.array(FINAL["sac"]), np.array(FINAL["td3"])
    widths = " | ".join(f"{seedcount.half_width(np.std(sac, ddof=1), n):.1f}" for n in seedcount.SEED_COUNTS)
    assert f"| {TASK} | sac | 1,000 | 5 | 312.0 | {np.std(sac, ddof=1):.1f} | {widths} |" in out
    diff = sac.mean() - td3.mean()
    needed = int(seedcount.seeds_needed(diff, np.std(sac, ddof=1), np.std(td3, ddof=1)))
    assert f"| +{diff:.1f} | {diff:.1f} | {needed} |" in out
    assert "bootstrapping the variance of 5 seeds and is itself rough" in out


def test_cli_takes_a_difference_to_detect(tmp_path, monkeypatch, capsys):
    folder = write_folder(tmp_path)
    assert cli_main(monkeypatch, "seeds", str(folder), "--a", "sac", "--b", "td3", "--task", TASK, "--delta", "-10") == 0
    sac, td3 = np.array(FINAL["sac"]), np.array(FINAL["td3"])
    needed = int(seedcount.seeds_needed(10.0, np.std(sac, ddof=1), np.std(td3, ddof=1)))
    assert f"| +{sac.mean() - td3.mean():.1f} | 10.0 | {needed} |" in capsys.readouterr().out


@pytest.mark.parametrize("args, expected", [
    (["--a", "sca", "--b", "td3"], "unknown agent 'sca'; did you mean sac?"),
    (["--a", "sac", "--b", "td3", "--task", "walker-run"], "unknown task 'walker-run'"),
    (["--a", "sac", "--b", "ddpg"], "ddpg on cartpole-swingup has 1 seed"),
    (["--a", "sac", "--b", "td3", "--delta", "0"], "--delta must be a nonzero difference"),
    (["--a", "sac", "--b", "sac"], "--a and --b are both sac"),
])
def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys, args, expected):
    folder = write_folder(tmp_path)
    assert cli_main(monkeypatch, "seeds", str(folder), *args) == 2
    err = capsys.readouterr().err
    assert err.startswith("harness: error:") and expected in err and len(err.strip().splitlines()) == 1, err


def test_cli_asks_for_a_difference_where_the_means_are_equal(tmp_path, monkeypatch, capsys):
    folder = write_folder(tmp_path, {"sac": FINAL["sac"], "td3": FINAL["sac"][::-1]})
    assert cli_main(monkeypatch, "seeds", str(folder), "--a", "sac", "--b", "td3") == 2
    assert "the same mean on cartpole-swingup; give --delta" in capsys.readouterr().err
    assert cli_main(monkeypatch, "seeds", str(folder), "--a", "sac", "--b", "td3", "--delta", "20") == 0
