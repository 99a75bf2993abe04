"""`harness report` on a small synthetic results folder whose numbers are known in advance."""

import json
import statistics
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from agents import AGENTS, AgentSpec
from conftest import cli_main
from harness import reference, report, runstate, stats, store
from harness.report import aggregates
from harness.report.aggregates import aggregate_table, improvement_table
from harness.report.bands import bandless, bandless_note, curve
from harness.report.builtin import ordered
from harness.report.curves import learning_curves_figure, published_entries
from harness.report.merge import merge, read_runs
from harness.report.normalisation import Normalisation, dmc, normalisation
from harness.report.overestimation import soft_critics
from harness.report.pairs import pairs_table
from harness.report.protocol import protocol_text, run_protocol, shared_protocol
from harness.report.scores import at_budget, seed_scores
from harness.report.style import EXTRA_COLORS, FIXED_YLIM, TINY_SPAN, YLIMS, Style, palette, return_label, save
from harness.report.temperature import temperature_figure

SUITE = "synth"
STEPS = list(range(0, 500_001, 50_000))
BASE = {("sac", "cartpole-swingup"): 300.0, ("sac", "reacher-easy"): 200.0,
        ("td3", "cartpole-swingup"): 100.0, ("td3", "reacher-easy"): 50.0}
OFFSET = [0.0, 10.0, 20.0, 100.0]  # per seed; seed 3 is the outlier the IQM drops
EPISODES = 2  # evaluation episodes per evaluation
CONFIG = {"steps": 500_000, "gamma": 0.99, "eval_episodes": EPISODES, "action_repeat": 1}
PROTOCOL = {"eval_episodes": EPISODES, "eval_action": "deterministic (tanh of the mean for SAC)"}
OURS = run_protocol({"config": CONFIG, "protocol": PROTOCOL})
START = {"time": "2026-01-01T00:00:00+00:00", "git_commit": "0123456789abcdef", "machine": {"cpu": "test cpu"}}
RESUMED = 300_000  # sac/cartpole-swingup's second start; sac/reacher-easy's seeds 2-3 have only this one on record


def dmc_norm(frame: pd.DataFrame) -> Normalisation:
    """Every task of `frame` anchored as a DMC task of 1000 steps is."""
    return Normalisation({t: dmc(1000) for t in frame["task"].unique()}, {})


def episode_return(agent: str, task: str, seed: int, step: int, episode: int) -> float:
    """EPISODES = 2 episodes per evaluation returning +0 and +1: a seed's score is base + step/1000 + offset + 0.5."""
    return BASE[agent, task] + step / 1000 + OFFSET[seed] + episode


def make_suite(root: Path) -> Path:
    """sac and td3 on two tasks, 4 seeds; td3/reacher-easy seed 3 is still running at 300k,
    td3/cartpole-swingup seed 3 has not started, and sac/reacher-easy trained as two groups.
    Only sac's runs record their starts, as old runs did: some of them, or none."""
    for (agent, task) in BASE:
        for seed in range(4):
            run = store.run_dir(root, SUITE, agent, task, seed)
            meta = {"agent": agent, "task": task, "seed": seed, "config": CONFIG, "protocol": PROTOCOL}
            if (agent, task) == ("sac", "reacher-easy"):
                meta["group_seeds"] = [0, 1] if seed < 2 else [2, 3]
                meta["starts"] = [{**START, "step": 0 if seed < 2 else RESUMED}]
            if (agent, task) == ("sac", "cartpole-swingup"):
                meta["starts"] = [{**START, "step": 0}, {**START, "step": RESUMED}]
            store.write_json(run / "config.json", meta)
            if (agent, task, seed) == ("td3", "cartpole-swingup", 3):
                runstate.queue(run)
                continue
            last = 300_000 if (agent, task, seed) == ("td3", "reacher-easy", 3) else 500_000
            evals = [{"agent": agent, "task": task, "seed": seed, "step": step, "episode": ep,
                      "return": episode_return(agent, task, seed, step, ep),
                      "discounted_return": episode_return(agent, task, seed, step, ep) / 10,
                      "q_initial": episode_return(agent, task, seed, step, ep) / 8, "wall_time_s": step / 1e4}
                     for step in STEPS if step <= last for ep in range(EPISODES)]
            train = [{"agent": agent, "task": task, "seed": seed, "step": step, "episode": i, "return": 1.0,
                      "length": 1000, "alpha": 0.5 * 0.99 ** i if agent == "sac" else None,
                      "entropy": 1.0 - i / 100 if agent == "sac" else None, "steps_per_s": 100.0}
                     for i, step in enumerate(range(1000, last + 1, 5000))]
            store.write_rows(run / "evals.parquet", evals, store.EVAL_SCHEMA)
            store.write_rows(run / "train.parquet", train, store.TRAIN_SCHEMA)
            (runstate.progress if last < 500_000 else runstate.finish)(run, last, None)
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
    # The seed stopped at 300k is partial: in no table, at the final step nor at 100k, where it stood.
    assert cell(perf, "final", "td3", "reacher-easy")["n_seeds"] == 3
    assert cell(perf, "final", "td3", "reacher-easy")["mean"] == pytest.approx(560.5)
    assert cell(perf, "100k", "td3", "reacher-easy")["n_seeds"] == 3
    assert cell(perf, "100k", "td3", "reacher-easy")["mean"] == pytest.approx(50 + 100 + 10 + 0.5)
    assert cell(perf, "final", "td3", "cartpole-swingup")["n_seeds"] == 3  # seed 3 is pending
    assert cell(perf, "200k", "sac", "cartpole-swingup")["mean"] == pytest.approx(300 + 200 + 32.5 + 0.5)  # mean offset 32.5
    assert cell(perf, "200k", "td3", "reacher-easy")["n_seeds"] == 3
    # Nothing reached 1M, and the 500k rows are exactly the final ones: one table for both.
    assert set(perf["budget"]) == {"final", "100k", "200k"}


def test_the_report_says_how_many_seeds_each_pair_needs(made):
    from harness import seedcount

    out, path = made
    needs = pd.read_csv(out / "tables" / "seeds_needed.csv")
    assert "### How many seeds" in path.read_text()
    assert sorted(needs["task"]) == ["cartpole-swingup", "reacher-easy"]
    offsets = np.array(OFFSET)
    for r in needs.itertuples():
        # sac's four seeds against td3's three at 500k (td3's fourth is pending or stopped at 300k).
        sac = BASE["sac", r.task] + 500 + offsets + 0.5
        td3 = BASE["td3", r.task] + 500 + offsets[:3] + 0.5
        assert (r.agent, r.other, r.step, r.n_agent, r.n_other) == ("sac", "td3", 500_000, 4, 3)
        assert r.mean_diff == pytest.approx(sac.mean() - td3.mean())
        assert r.seeds_needed == seedcount.seeds_needed(r.mean_diff, np.std(sac, ddof=1), np.std(td3, ddof=1))
        assert r.needed_low <= r.needed_high
    widths = pd.read_csv(out / "tables" / "seed_half_widths.csv").set_index(["agent", "task"])
    assert widths.at[("sac", "cartpole-swingup"), "half_width_5"] == pytest.approx(
        seedcount.half_width(np.std(offsets, ddof=1), 5))


def test_published_numbers_sit_beside_ours_at_the_same_step(made):
    out, _ = made
    perf = pd.read_csv(out / "tables" / "performance.csv", keep_default_na=False)
    ours = [400.5, 410.5, 420.5, 500.5]  # sac/cartpole-swingup at 100k: 300 + 100 + offset + 0.5
    z = (statistics.mean(ours) - 835.0) / np.sqrt(statistics.variance(ours) / 4 + 9.5**2 / 3)
    published = cell(perf, "100k", "sac", "cartpole-swingup")["published"].split("; ")
    # Each with the fields of its protocol that differ from ours (2 deterministic episodes, action repeat 1).
    assert (f"TD-MPC2 repo: 835.0 ± 9.5 (n=3), z {z:+.1f} ⚠ protocol: episodes ?, policy ?, action repeat 2"
            in published)
    assert "pytorch_sac: 828.9 (n=1) ⚠ protocol: 10 episodes" in published  # 1 seed: no z
    assert "SpinningUp (LQNew)" in cell(perf, "100k", "td3", "cartpole-swingup")["published"]
    at_200k = [500.5, 510.5, 520.5, 600.5]  # 300 + 200 + offset + 0.5
    z = (statistics.mean(at_200k) - 842.0) / np.sqrt(statistics.variance(at_200k) / 4 + 3.4**2 / 3)
    assert f"TD-MPC2 repo: 842.0 ± 3.4 (n=3), z {z:+.1f}" in cell(perf, "200k", "sac", "cartpole-swingup")["published"]
    assert cell(perf, "final", "sac", "reacher-easy")["published"] == ""  # no reference for reacher-easy


def test_at_budget_reads_the_last_evaluation_before_it_from_seeds_that_got_there():
    scores = pd.DataFrame({"agent": "a", "task": "t", "seed": [0, 0, 0, 1, 1],
                           "step": [0, 60_000, 120_000, 0, 60_000], "return": [1.0, 2.0, 3.0, 10.0, 20.0]})
    vals = at_budget(scores, 100_000)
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
    assert (final["other"], final["probability"], final["ci_high"]) == ("td3", 1.0, 1.0)
    # Every sac run beats every td3 run on both tasks: the interval then depends only on how many
    # runs each side has per task (as pairs.csv counts them), and it is not the bootstrap's [1, 1].
    pairs = pd.read_csv(out / "tables" / "pairs.csv")
    pairs = pairs[(pairs["agent"] == "sac") & (pairs["other"] == "td3")]
    above = [np.arange(n) + 10.0 for n in pairs["n_agent"]]
    below = [np.arange(n, dtype=float) for n in pairs["n_other"]]
    assert final["ci_low"] == pytest.approx(stats.probability_of_improvement_ci(above, below)[1])
    assert 0.5 < final["ci_low"] < 0.95


def test_value_episodes_are_scored_as_evaluation_episodes_are():
    """values.parquet's extra episodes: each seed's mean at each evaluation, by the same function."""
    values = pd.DataFrame({"agent": "sac", "task": "t", "seed": [1, 1, 0, 0], "step": 10, "episode": [0, 1, 0, 1],
                           "q_initial": [1.0, 3.0, 5.0, 7.0], "soft_return": [0.0, 2.0, 4.0, 8.0]})
    scored = seed_scores(values, ("q_initial", "soft_return"))
    assert scored[["seed", "q_initial", "soft_return"]].values.tolist() == [[0, 6.0, 6.0], [1, 2.0, 1.0]]


def test_aggregates_are_deterministic_under_a_seed(suite):
    scores = seed_scores(store.load(suite, "evals"))
    a, b = aggregate_table(scores, dmc_norm(scores), 5, 200), aggregate_table(scores, dmc_norm(scores), 5, 200)
    pd.testing.assert_frame_equal(a, b)
    assert not a["ci_low"].equals(aggregate_table(scores, dmc_norm(scores), 6, 200)["ci_low"])


BAND_SEEDS = pd.DataFrame({"step": [0, 0, 0], "return": [1.0, 2.0, 6.0]})  # mean 3, sample std sqrt(7)


@pytest.mark.parametrize("band, half", [
    ("std", np.sqrt(7)),
    ("ci", 4.302652729749464 * np.sqrt(7) / np.sqrt(3)),  # t(0.975, 2 degrees of freedom), from a t table
    ("none", 0.0),
])
def test_bands_around_the_mean(band, half):
    c = curve(BAND_SEEDS, "return", band).iloc[0]
    assert (c["mean"], c["lo"], c["hi"]) == pytest.approx((3.0, 3.0 - half, 3.0 + half))


def test_minmax_band_is_the_seeds_range():
    c = curve(BAND_SEEDS, "return", "minmax").iloc[0]
    assert (c["lo"], c["hi"]) == (1.0, 6.0)


def test_the_t_interval_covers_at_about_the_nominal_rate_with_5_seeds():
    """Where the percentile bootstrap of the mean undercovers with 5 seeds (about 0.83 here), t holds 0.95."""
    rng = np.random.default_rng(0)
    trials = 2000
    draws = rng.normal(10.0, 3.0, size=(trials, 5))
    covered = 0
    for x in draws:
        c = curve(pd.DataFrame({"step": 0, "return": x}), "return", "ci").iloc[0]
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


def test_a_partial_run_is_said_to_be_in_the_curves_and_in_no_table(made):
    _, path = made
    text = path.read_text()
    assert "The curves hold the evaluations so far of 1 run not done (partial: listed under Runs)" in text
    assert "Runs not known to be done (partial: their evaluations so far are in the curves, and in no table" in text


def test_a_run_kept_without_status_json_is_done_where_its_evaluations_reach_its_steps(tmp_path):
    # Results saved before the harness wrote status.json: the evaluations are the whole record. A run
    # evaluated to its planned steps is final; one evaluated part-way, or with an unreadable
    # status.json, is not.
    suite = make_suite(tmp_path)
    for agent, task, seed, cut in [("sac", "cartpole-swingup", 0, None), ("sac", "cartpole-swingup", 1, 200_000),
                                   ("sac", "reacher-easy", 0, "garbage")]:
        run = store.run_dir(tmp_path, SUITE, agent, task, seed)
        if cut == "garbage":
            (run / "status.json").write_text("{not json")
            continue
        (run / "status.json").unlink()
        if cut:
            evals = pd.read_parquet(run / "evals.parquet")
            store.write_rows(run / "evals.parquet", evals[evals["step"] <= cut].to_dict("records"),
                             store.EVAL_SCHEMA)
    runs = merge([suite])[0].set_index(["agent", "task", "seed"])
    assert runs.loc[("sac", "cartpole-swingup", 0), ["state", "step"]].tolist() == ["done", 500_000]
    assert "no status.json" in runs.loc[("sac", "cartpole-swingup", 0), "reason"]
    assert runs.loc[("sac", "cartpole-swingup", 1), "state"] == "unknown"
    assert runs.loc[("sac", "reacher-easy", 0), "state"] == "unknown"
    # every command reads a run's state as the report does
    assert runstate.state(store.run_dir(tmp_path, SUITE, "sac", "cartpole-swingup", 0)) == "done"
    assert runstate.state(store.run_dir(tmp_path, SUITE, "sac", "cartpole-swingup", 1)) == "unknown"


def test_compute_table_gives_each_groups_wall_time_and_throughput(made):
    # wall_time_s = step / 1e4, so a group that reached 500k took 50 s; seeds' steps add up.
    text = made[1].read_text()
    assert "| sac | cartpole-swingup | 4 | 1 | 500,000 | 0.01 | 40000 |" in text
    assert "| td3 | reacher-easy | 4 | 1 | 300,000 | 0.01 | 36000 |" in text
    assert "| td3 | cartpole-swingup | 3 | 1 | 500,000 | 0.01 | 30000 |" in text  # seed 3 never started
    assert "| sac | reacher-easy | 4 | 2 | 500,000 | 0.03 | 20000 |" in text  # two groups of 50 s each


def test_the_starts_table_lists_every_start_and_says_what_was_not_recorded(made):
    starts = pd.read_csv(made[0] / "tables" / "starts.csv", keep_default_na=False, na_values={"step": [""]},
                         dtype={"step": "Int64"})

    def of(agent: str, task: str, seeds: str) -> pd.DataFrame:
        return starts[(starts["agent"] == agent) & (starts["task"] == task) & (starts["seeds"] == seeds)]

    assert of("sac", "cartpole-swingup", "0–3")[["step", "note"]].values.tolist() == [[0, ""], [RESUMED, ""]]
    assert of("sac", "reacher-easy", "0–1")[["step", "note"]].values.tolist() == [[0, ""]]
    assert of("sac", "reacher-easy", "2–3")[["step", "note"]].values.tolist() == [
        [RESUMED, "earlier starts not recorded"]]
    td3 = of("td3", "reacher-easy", "0–3")
    assert td3["step"].isna().all() and list(td3["note"]) == ["starts not recorded; the commit is the latest start's"]


def test_cli_report_defaults_to_reports_suite(suite, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code = cli_main(monkeypatch, "report", str(suite), "--reps", "50", "--band", "std", "--per-seed", "--ylim", "fixed")
    assert code == 0, capsys.readouterr()
    assert (tmp_path / "reports" / SUITE / "report.md").is_file()


def test_cli_report_on_a_folder_without_runs_exits_2(tmp_path, monkeypatch, capsys):
    assert cli_main(monkeypatch, "report", str(tmp_path)) == 2
    err = capsys.readouterr().err
    assert err.startswith("harness: error: no runs under") and err.count("\n") == 1


def test_the_same_runs_published_twice_count_once():
    refs = reference.load()
    walk = refs[(refs["agent"] == "sac") & (refs["task"] == "humanoid-walk") & (refs["env_steps"] == 500_000)]
    assert list(walk["mean_return"]).count(185.1) == 1  # SimBa's runs, also shipped as SimbaV2's baseline
    assert "SimBa repo" in set(walk["label"])
    assert not reference.republished(refs).any()
    # TD-MPC2's and pytorch_sac's humanoid-walk agree at 100k (1.1 ± 0.3, 3 seeds) but not later: both stay.
    first = refs[(refs["agent"] == "sac") & (refs["task"] == "humanoid-walk") & (refs["env_steps"] == 100_000)]
    assert {"TD-MPC2 repo", "pytorch_sac"} <= set(first["label"])


def test_a_runs_protocol_names_its_return_axis():
    assert return_label(OURS) == f"return, {EPISODES} deterministic episodes"
    assert return_label(run_protocol({})) == "evaluation return"  # nothing on record, nothing claimed


def test_the_evaluation_policy_is_read_from_its_field_and_from_an_older_files_prose():
    both = {"eval_policy": "stochastic", "eval_action": "deterministic (tanh of the mean for SAC)"}
    assert run_protocol({"protocol": both})["policy"] == "stochastic"  # the field, not the prose
    assert OURS["policy"] == "deterministic"  # PROTOCOL has eval_action alone, as files written before the field
    assert run_protocol({"protocol": {"eval_action": "the mode"}})["policy"] == "unknown"
    assert store.config_problem({"config": {}, "protocol": {"eval_policy": 1}}) == "protocol.eval_policy must be str, got 1"
    # A foreign folder's policy is text to show, never markup or mathtext.
    odd = {**OURS, "policy": "<b>$x$</b>"}
    assert "of the \\<b\\>\\$x\\$\\</b\\> policy" in protocol_text(odd)
    assert return_label(odd) == f"return, {EPISODES} <b>\\$x\\$</b> episodes"


def test_protocol_differences_name_what_a_published_row_measured_otherwise():
    refs = reference.load()
    dreamer = refs[refs["label"] == "DreamerV3 scores"].iloc[0]
    spinning_up = refs[refs["label"] == "SpinningUp (LQNew)"].iloc[0]
    ten = {**OURS, "episodes": spinning_up["episodes"]}  # our protocol with SpinningUp's episode count
    assert reference.protocol_differences(dreamer, ten) == [
        "logged episode", "1 episode", "policy ?", "action repeat ?"]
    assert reference.protocol_differences(spinning_up, ten) == []


def test_each_performance_table_says_how_many_comparisons_it_makes(made):
    # At 100k, 200k and the final 500k alike: sac/cartpole-swingup has a z against TD-MPC2, SimBa and SimbaV2
    # (pytorch_sac has one seed), td3/cartpole-swingup against SpinningUp; all four measured otherwise.
    text = made[1].read_text()
    assert text.count("This table makes 4 comparisons with a z, 4 of them across protocols (⚠).") == 3
    assert f"about {4 / 20:.1f} of them would still reach |z| ≥ 2 by chance alone" in text


FIVE = {"cartpole-swingup": 800.0, "cheetah-run": 300.0, "humanoid-walk": 2.0, "reacher-hard": 500.0,
        "walker-run": 400.0}  # the top of each task's rising returns


def rising(tops: dict[str, float], seeds: int = 2) -> pd.DataFrame:
    """sac's and td3's scores, rising from 0 to each task's top (each seed a tenth higher than the last) by 100k."""
    steps = (0, 50_000, 100_000)
    return pd.DataFrame([{"agent": agent, "task": task, "seed": seed, "step": step,
                          "return": top * step / steps[-1] * (1 + seed / 10)}
                         for agent in ("sac", "td3") for task, top in tops.items() for seed in range(seeds)
                         for step in steps])


def style(ylim: str = "task") -> Style:
    return Style(palette(["sac", "td3"]), "std", ylim, OURS)


def test_learning_curves_fill_every_slot_with_a_panel_or_the_key():
    fig = learning_curves_figure(rising(FIVE), reference.load(), style(), per_seed=False, norm=dmc_norm(rising(FIVE)))
    drawn = [ax for ax in fig.axes if ax.lines or ax.collections]
    keys = [ax for ax in fig.axes if ax.get_legend() is not None]
    assert all(ax.get_visible() for ax in fig.axes)
    assert len(drawn) == 2 * len(FIVE)  # each task's curves, and the published points beside them
    assert len(keys) == 1 and not keys[0].axison  # the sixth slot of the 3 × 2 grid holds the key
    assert set(fig.axes) == set(drawn) | set(keys)


def test_one_task_with_a_long_key_below_keeps_a_panel_of_the_usual_height():
    # cheetah-run alone, with the published sources beside it: the key below it runs to ten lines.
    curves = rising({"cheetah-run": 300.0})
    fig = learning_curves_figure(curves, reference.load(), style(), per_seed=False, norm=dmc_norm(curves))
    fig.draw_without_rendering()
    panel = next(ax for ax in fig.axes if ax.lines and ax.get_title() == "cheetah-run")
    assert panel.get_position().height * fig.get_figheight() > 2.0  # inches; it was squashed to under 1


def test_the_y_range_is_per_task_or_fixed_and_a_tiny_range_says_so():
    no_refs = reference.load()[:0]
    tiny = {task for task, top in FIVE.items() if top < TINY_SPAN}  # the others span many times more
    assert tiny == {"humanoid-walk"}
    for ylim in YLIMS:
        fig = learning_curves_figure(rising(FIVE), no_refs, style(ylim), per_seed=False, norm=dmc_norm(rising(FIVE)))
        panels = {ax.get_title().splitlines()[0]: ax for ax in fig.axes if ax.lines}
        assert set(panels) == set(FIVE)
        for task, ax in panels.items():
            assert ax.get_ylabel() == return_label(OURS)
            assert ("our returns span only" in ax.get_title()) == (task in tiny)
            if ylim == "fixed":
                assert ax.get_ylim() == FIXED_YLIM
            else:
                top = ax.get_ylim()[1]
                assert top < FIXED_YLIM[1] and (task not in tiny or top < TINY_SPAN)


def test_cli_report_rejects_an_unknown_y_range_in_one_line(suite, tmp_path, monkeypatch, capsys):
    assert cli_main(monkeypatch, "report", str(suite), "--out", str(tmp_path), "--ylim", "wide") == 2
    assert capsys.readouterr().err.strip() == "harness: error: --ylim must be one of task, fixed, got 'wide'"


def test_published_sources_are_keyed_in_their_agents_colours():
    refs = reference.load()
    shown = refs[(refs["label"] == "SpinningUp (LQNew)") & (refs["task"] == "cartpole-swingup")]
    agents = ordered(shown["agent"].unique())
    assert len(agents) > 1
    st = Style(palette(agents), "ci", "task", OURS)
    (handle, label), = published_entries(shown, ["SpinningUp (LQNew)"], st)
    assert [marker.get_color() for marker in handle] == [st.color(a) for a in agents]
    assert "⚠" in label and "episodes" in label  # SpinningUp averages 10 episodes, these runs 2


def test_agents_of_one_report_never_share_a_colour():
    agents = ["sac", "sac.precision-bf16", "sac.precision-fp32", "td3"]
    colors = palette(agents)
    assert len(set(colors.values())) == len(agents) and colors["sac"] == AGENTS["sac"].color


def test_a_built_in_agent_takes_its_place_and_colour_from_its_spec(monkeypatch):
    """Any agent from elsewhere follows the built-in ones, by name, in a spare colour."""
    monkeypatch.setitem(AGENTS, "sac-new", AgentSpec(AGENTS["sac"].cls, AGENTS["sac"].params, "a new one", "tab:brown"))
    names = ["my_pkg:Agent", "sac-new", "td3", "sac"]
    assert ordered(names) == ["sac", "td3", "sac-new", "my_pkg:Agent"]
    colors = palette(names)
    assert colors["sac-new"] == "tab:brown" and colors["sac"] == AGENTS["sac"].color
    assert colors["my_pkg:Agent"] == EXTRA_COLORS[0]


def test_two_arms_of_one_agent_take_far_apart_hues():
    import colorsys
    from matplotlib.colors import to_rgb

    colors = palette(["sac.precision-bf16", "sac.precision-fp32"])
    hue = [colorsys.rgb_to_hsv(*to_rgb(c))[0] for c in colors.values()]
    assert 0.25 <= abs(hue[0] - hue[1]) <= 0.75  # at least a quarter of the hue circle apart


def test_a_sweep_is_coloured_in_the_order_of_its_values():
    from matplotlib.colors import to_rgb

    members = {"sac-fixed.alpha-0.1": 0.1, "sac-fixed.alpha-0.001": 0.001, "sac-fixed.alpha-0.01": 0.01}
    colors = palette(["sac", "td3", *members], {("sac-fixed", "alpha"): members})
    # plasma runs dark to light: each larger value a brighter colour
    brightness = [sum(to_rgb(colors[a])) for a in sorted(members, key=members.get)]
    assert brightness == sorted(brightness) and len(set(brightness)) == 3
    assert colors["sac"] == AGENTS["sac"].color and colors["td3"] == AGENTS["td3"].color
    assert len(set(colors.values())) == 5
    # A sweep of one value (a suite may name one) takes the colormap's first colour.
    one = palette(["sac", "sac-fixed.alpha-0.05"], {("sac-fixed", "alpha"): {"sac-fixed.alpha-0.05": 0.05}})
    assert one["sac-fixed.alpha-0.05"] != one["sac"]


def test_each_pair_task_by_task(made):
    import scipy.stats

    out, _ = made
    pairs = pd.read_csv(out / "tables" / "pairs.csv").set_index(["task", "agent", "other"])
    row = pairs.loc[("cartpole-swingup", "sac", "td3")]
    sac = np.array([800.5, 810.5, 820.5, 900.5])  # 300 + 500k/1000 + offset + 0.5, seeds 0-3
    td3 = np.array([600.5, 610.5, 620.5])  # 100 + 500 + offset + 0.5; seed 3 never started
    assert (row["n_agent"], row["n_other"], row["step"]) == (4, 3, 500_000)
    assert row["iqm_agent"] == pytest.approx((810.5 + 820.5) / 2) and row["iqm_other"] == pytest.approx(610.5)
    assert row["mean_diff"] == pytest.approx(222.5)
    # Welch: standard error from each side's own variance, Welch-Satterthwaite degrees of freedom.
    va, vb = sac.var(ddof=1) / 4, td3.var(ddof=1) / 3
    dof = (va + vb) ** 2 / (va**2 / 3 + vb**2 / 2)
    half = scipy.stats.t.ppf(0.975, dof) * np.sqrt(va + vb)
    assert (row["diff_low"], row["diff_high"]) == pytest.approx((222.5 - half, 222.5 + half))
    assert row["probability"] == 1.0


def test_a_pair_is_compared_where_both_sides_stood_not_at_each_ones_end():
    rows = [{"agent": agent, "task": "cartpole-swingup", "seed": seed, "step": step, "return": 10.0 * step + seed}
            for agent, last in (("sac", 30), ("td3", 20)) for seed in range(3) for step in range(0, last + 1, 10)]
    row = pairs_table(pd.DataFrame(rows), [("sac", "td3")], seed=0, reps=50).iloc[0]
    assert (row["step"], row["n_agent"], row["n_other"], row["mean_diff"]) == (20, 3, 3, 0.0)


def test_a_cell_shows_one_iqm_interval_in_every_pair_it_is_in():
    rows = [{"agent": agent, "task": "cartpole-swingup", "seed": seed, "step": 10, "return": float(seed * k)}
            for k, agent in enumerate(["sac", "td3", "ddpg"], start=1) for seed in range(5)]
    t = pairs_table(pd.DataFrame(rows), [("sac", "td3"), ("sac", "ddpg")], seed=0, reps=200)
    assert t["iqm_agent_low"].nunique() == 1 and t["iqm_agent_high"].nunique() == 1


def test_the_final_probability_of_improvement_holds_a_cell_still_training_where_the_other_stood():
    # sac is ahead at every step, but its step 20 would lose to td3's step 30 were each at its end.
    rows = [{"agent": agent, "task": "cartpole-swingup", "seed": seed, "step": step,
             "return": float(step + (5 if agent == "sac" else 0) + seed)}
            for agent, last in (("sac", 20), ("td3", 30)) for seed in range(3) for step in range(0, last + 1, 10)]
    poi = improvement_table(pd.DataFrame(rows), [("sac", "td3")])
    assert poi.set_index("budget").at["final", "probability"] > 0.5


def test_the_same_results_give_the_same_figure_files(suite, made, tmp_path):
    """No date and no object-id hashes in the SVGs, so a regenerated report diffs clean."""
    out, _ = made
    again = tmp_path / "again"
    report.write_report(suite, again, reps=200)
    for svg in sorted((out / "figures").glob("*.svg")):
        assert svg.read_bytes() == (again / "figures" / svg.name).read_bytes(), svg.name


def test_a_variant_not_started_yet_is_no_unknown_agent():
    # A queued run has no config.json, so nothing names its base agent: it must not be warned about
    # (or judged) as an agent of unknown code, while a started one is judged by its base.
    runs = pd.DataFrame([
        {"agent": "sac-fixed.alpha-0.1", "base_agent": "sac-fixed", "configured": True, "soft_critic": None},
        {"agent": "sac-fixed.alpha-0.3", "base_agent": "sac-fixed.alpha-0.3", "configured": False, "soft_critic": None},
        {"agent": "td3", "base_agent": "td3", "configured": True, "soft_critic": None},
    ])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert soft_critics(runs) == {"sac-fixed.alpha-0.1"}


def test_runs_not_started_yet_leave_the_protocol_as_the_started_ones_say(tmp_path):
    root = make_suite(tmp_path)
    (store.run_dir(tmp_path, SUITE, "td3", "cartpole-swingup", 3) / "config.json").unlink()  # queued, as planning leaves it
    runs = read_runs(root)
    assert not runs["configured"].all()
    assert shared_protocol(runs) == OURS


def test_a_sweeps_members_are_listed_in_the_order_of_their_values():
    names = ["sac-fixed.alpha-10", "td3", "sac-fixed.alpha-3", "sac-fixed.alpha-3e-05", "sac", "sac-fixed.alpha-0.3"]
    assert ordered(names) == ["sac", "td3", "sac-fixed.alpha-3e-05", "sac-fixed.alpha-0.3",
                                     "sac-fixed.alpha-3", "sac-fixed.alpha-10"]


def test_a_title_wider_than_its_figure_is_saved_whole(tmp_path):
    from matplotlib.figure import Figure
    from matplotlib.image import imread

    fig = Figure(figsize=(3, 2), layout="constrained")
    fig.subplots().plot([0, 1], [0, 1])
    title = fig.suptitle("a title far wider than a single three-inch panel, as a one-task report has it")
    save(fig, tmp_path, "narrow")
    width_px = title.get_window_extent().width * 110 / fig.dpi  # the PNG is saved at 110 dpi
    assert imread(tmp_path / "narrow.png").shape[1] >= width_px


def test_a_temperature_axis_with_few_powers_of_ten_is_labelled_between_them():
    # alpha from 0.08 down to 0.006, as learned alpha falls on cartpole-swingup: a decade, which
    # labelled by decade alone shows a single tick (0.01).
    steps = np.arange(1_000, 30_001, 1_000)
    train = pd.DataFrame({"agent": "sac", "task": "cartpole-swingup", "seed": 0, "step": steps,
                          "alpha": np.geomspace(0.08, 0.006, len(steps)), "entropy": -1.0})
    fig = temperature_figure(train, Style(palette(["sac"]), "none", "task", OURS),
                             {"cartpole-swingup": 1})
    ax = fig.axes[0]
    lo, hi = ax.get_ylim()
    shown = [t for t in ax.yaxis.get_majorticklocs() if lo <= t <= hi]
    assert ax.get_yscale() == "log" and len(shown) >= 3, shown


def test_a_curve_fewer_than_3_seeds_reached_is_named_and_drawn_seed_by_seed():
    scores = rising({"cheetah-run": 300.0, "walker-run": 400.0}, seeds=3)
    short = (scores["agent"] == "td3") & (scores["task"] == "walker-run") & (scores["seed"] == 2)
    scores = scores[~(short & (scores["step"] == 100_000))]  # td3's seed 2 on walker-run stopped at 50k
    assert bandless(scores, "std") == bandless(scores, "ci") == ["td3 on walker-run"]
    assert bandless(scores, "minmax") == bandless(rising(FIVE, seeds=3), "std") == []
    assert bandless(rising(FIVE), "ci") == [f"{a} on {t}" for a in ("sac", "td3") for t in sorted(FIVE)]
    fig = learning_curves_figure(scores, reference.load()[:0], style(), per_seed=False, norm=dmc_norm(scores))
    assert ("no band where fewer than 3 seeds were evaluated: each seed's line instead (td3 on walker-run)"
            in " ".join(fig._suptitle.get_text().split()))
    walker = next(ax for ax in fig.axes if ax.get_title() == "walker-run")
    assert len(walker.lines) == 2 + 3  # each agent's mean, and td3's three seeds
    assert bandless_note(["a", "b", "c", "d"]) == "; no band where fewer than 3 seeds were evaluated (4 curves)"
    steps = np.arange(1_000, 30_001, 1_000)
    train = pd.DataFrame({"agent": "sac", "task": "cartpole-swingup", "seed": 0, "step": steps,
                          "alpha": np.geomspace(0.08, 0.006, len(steps)), "entropy": -1.0})
    for band, said in (("ci", True), ("minmax", False)):
        fig = temperature_figure(train, Style(palette(["sac"]), band, "task", OURS),
                                 {"cartpole-swingup": 1})
        assert ("(sac on cartpole-swingup)" in fig._suptitle.get_text()) == said


def test_the_aggregates_say_the_seeds_a_task_the_report_pools(made):
    """sac pools 4 seeds a task, td3 3 (a seed partial, a seed pending): the (n − 1)/n the intervals keep
    is said at those, the coverage simulated at 5 tasks × 5 seeds as measured."""
    text = " ".join((made[0] / "report.md").read_text().split())
    assert ("With 3–4 seeds a task they cover less often than 95%: resampling n seeds scales a task's variance by "
            "(n − 1)/n, (3 − 1)/3 to (4 − 1)/4 here, and takes no account of the spread being estimated from n; at 5 "
            "tasks × 5 seeds the mean's interval covered about 0.89 and the median's 0.86 in simulation") in text
    assert "5 seeds a task" not in text and "(5 − 1)/5" not in text
    norm = dmc_norm(pd.DataFrame({"task": ["t"]}))
    for seeds, said in (([2, 2], "With 2 seeds a task they cover less often than 95%: resampling 2 seeds scales each "
                                 "task's variance by (2 − 1)/2 and takes no account of the spread being estimated "
                                 "from 2; at 5 tasks × 5 seeds"),
                        ([5], "With 5 seeds a task they cover less often than 95%: resampling 5 seeds scales each "
                              "task's variance by (5 − 1)/5 and takes no account of the spread being estimated from 5; "
                              "at 5 tasks × 5 seeds the mean's interval covered about 0.89"),
                        ([], "seeds resampled within each task). Optimality gap:")):
        text = "\n".join(aggregates.lines(pd.DataFrame(columns=["budget"]), pd.DataFrame(), 200, norm, {"t"}, seeds))
        assert said in text


def test_the_improvement_caption_counts_the_comparisons_the_table_makes():
    # sac-td3 at both budgets, sac-ddpg only at the final one: three comparisons, not 2 pairs × 2 budgets.
    poi = pd.DataFrame([{"budget": b, "agent": "sac", "other": o, "probability": 0.6, "ci_low": 0.4,
                         "ci_high": 0.8, "n_tasks": 2} for b, o in (("final", "td3"), ("100k", "td3"),
                                                                     ("final", "ddpg"))])
    text = "\n".join(aggregates.lines(pd.DataFrame(columns=["budget"]), poi, 200, dmc_norm(pd.DataFrame({"task": ["t"]})), {"t"},
                                     [5]))
    assert "The table makes 3 comparisons (2 pairs, 2 budgets; a pair appears at a budget only where both" in text


def band_bottoms(ax) -> list[float]:
    return [float(p.vertices[:, 1].min()) for c in ax.collections for p in c.get_paths() if len(p.vertices)]


def test_with_two_seeds_a_curve_has_no_band_and_the_title_spans_the_returns_not_a_band():
    # Two seeds a tenth apart: their t interval would reach far below 0, and past the seeds themselves.
    scores = rising({"humanoid-walk": 2.0})
    fig = learning_curves_figure(scores, reference.load()[:0], Style(palette(["sac", "td3"]), "ci", "task", OURS),
                                 per_seed=False, norm=dmc_norm(scores))
    ax = next(ax for ax in fig.axes if ax.lines)
    assert min(band_bottoms(ax)) >= 0.0
    assert len(ax.lines) == 2 + 2 * 2  # each agent's mean and its two seeds
    assert f"span only 0.0–{2.0 * 1.1:.1f} of 0–1000" in ax.get_title()


def test_a_band_is_cut_at_the_score_range():
    # Three seeds at 0, 0 and 30: their t interval's lower end is below 0, where no return lies.
    scores = pd.DataFrame([{"agent": "sac", "task": "cheetah-run", "seed": s, "step": step, "return": r * step}
                           for s, r in enumerate((0.0, 0.0, 30.0)) for step in (0, 1)])
    fig = learning_curves_figure(scores, reference.load()[:0], style(), per_seed=False, norm=dmc_norm(scores))
    assert curve(scores, "return", "ci")["lo"].min() < 0
    assert min(band_bottoms(next(ax for ax in fig.axes if ax.lines))) == 0.0


def test_each_source_keeps_its_marker_whatever_else_a_report_shows():
    from harness.report.style import SOURCE_MARKERS

    refs = reference.load()
    assert set(refs["label"]) <= set(SOURCE_MARKERS)
    assert len(set(SOURCE_MARKERS.values())) == len(SOURCE_MARKERS)
    st = Style(palette(ordered(refs["agent"].unique())), "ci", "task", OURS)
    markers = {}
    for shown in (sorted(refs["label"].unique()), ["SimBa repo", "TD-MPC2 repo"], ["SimbaV2 repo", "SimBa repo"]):
        for (handle, _), label in zip(published_entries(refs[refs["label"].isin(shown)], shown, st), shown):
            markers.setdefault(label, set()).add(handle[0].get_marker())
    assert all(len(m) == 1 for m in markers.values()), markers


def test_a_published_number_two_arms_share_is_drawn_once_in_a_neutral_colour():
    from harness.report.merge import published_for_arms
    from harness.report.style import PUBLISHED_COLOR

    arms = ["sac.precision-bf16", "sac.precision-fp32"]
    refs = published_for_arms(reference.load(), {"sac": (["precision"], arms)})
    scores = rising({"walker-run": 400.0}, seeds=3).replace({"agent": {"sac": arms[0], "td3": arms[1]}})
    fig = learning_curves_figure(scores, refs, Style(palette(arms), "ci", "task", OURS), per_seed=False, norm=dmc_norm(scores))
    side = next(ax for ax in fig.axes if ax.get_title() == "published")
    published = reference.load()
    expected = published[(published["agent"] == "sac") & (published["task"] == "walker-run")
                         & (published["env_steps"] <= 100_000)]
    markers = [line for line in side.lines if line.get_marker() not in ("None", "", None, "_")]
    assert len(markers) == len(expected)
    assert {line.get_color() for line in markers} == {PUBLISHED_COLOR}


def test_a_figure_names_an_arm_by_the_settings_that_set_it_apart():
    from harness.report.labels import labels

    def run(agent: str, base: str, overrides: dict) -> dict:
        return {"agent": agent, "base_agent": base, "overrides": json.dumps(overrides)}

    runs = pd.DataFrame([
        run("sac.precision-bf16.seeding-seedsequence-1", "sac", {"precision": "bf16", "seeding": "seedsequence-1",
                                                                 "batch_size": 256}),
        run("sac.precision-fp32.seeding-unset", "sac", {"precision": "fp32", "seeding": None, "batch_size": 256}),
        run("sac-fixed.alpha-0.001", "sac-fixed", {"alpha": 0.001, "tau": 0.005}),
        run("sac-fixed.alpha-0.01", "sac-fixed", {"alpha": 0.01, "tau": 0.005}),
        run("td3-small", "td3", {"hidden": 16}),
        run("ddpg", "ddpg", {}),
    ])
    assert labels(runs) == {"sac.precision-bf16.seeding-seedsequence-1": "sac (precision=bf16, seeding=seedsequence-1)",
                            "sac.precision-fp32.seeding-unset": "sac (precision=fp32, seeding=unset)",
                            "sac-fixed.alpha-0.001": "sac-fixed (alpha=0.001)",
                            "sac-fixed.alpha-0.01": "sac-fixed (alpha=0.01)",
                            "td3-small": "td3 (hidden=16)", "ddpg": "ddpg"}
    arms = ["sac.precision-bf16.seeding-seedsequence-1", "sac.precision-fp32.seeding-unset"]
    scores = rising({"walker-run": 400.0}, seeds=3).replace({"agent": {"sac": arms[0], "td3": arms[1]}})
    fig = learning_curves_figure(scores, reference.load()[:0],
                                 Style(palette(arms), "ci", "task", OURS, labels(runs)), per_seed=False, norm=dmc_norm(scores))
    shown = [t.get_text() for legend in fig.legends for t in legend.get_texts()]
    assert "sac (precision=bf16, seeding=seedsequence-1)" in shown and not set(arms) & set(shown)


def test_neighbouring_settings_of_a_sweep_take_colours_far_apart():
    from matplotlib.colors import to_rgb

    def lab(color: str) -> np.ndarray:  # CIE L*a*b* of an sRGB colour, D65 white
        c = np.array(to_rgb(color))
        c = np.where(c > 0.04045, ((c + 0.055) / 1.055) ** 2.4, c / 12.92)
        xyz = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]]) @ c
        f = np.cbrt(xyz / np.array([0.95047, 1.0, 1.08883]))
        return np.array([116 * f[1] - 16, 500 * (f[0] - f[1]), 200 * (f[1] - f[2])])

    values = (0.001, 0.003, 0.01, 0.03, 0.1, 0.3)
    members = {f"sac-fixed.alpha-{v:g}": v for v in values}
    colors = palette(["sac", *members], {("sac-fixed", "alpha", ""): members})
    shades = [lab(colors[a]) for a in members]
    # plasma's first two of six were 17.6 apart (ΔE*76), purples a reader could not tell apart
    assert min(np.linalg.norm(a - b) for a, b in zip(shades, shades[1:])) > 25
    assert min(np.linalg.norm(lab(colors["sac"]) - s) for s in shades) > 25


def test_a_key_below_the_panels_reads_down_each_column_in_order():
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    from harness.report.style import legend, one_axes

    fig = Figure(figsize=(6.4, 4.8))
    names = [f"agent {k}" for k in range(7)]
    legend(one_axes(fig, fig.subplots()), [[(Line2D([], []), n) for n in names], [(Line2D([], []), "style")]])
    (key,) = fig.legends
    ncols = key._ncols
    assert ncols > 1
    texts = [t.get_text() for t in key.get_texts()]
    rows = len(texts) // ncols  # matplotlib fills a key down its columns
    columns = [[t for t in texts[c * rows:(c + 1) * rows] if t.strip()] for c in range(ncols)]
    # first the agents, down the first column and on down the next; then the style's row, at the left
    height = -(-len(names) // ncols)
    assert columns == [names[c * height:(c + 1) * height] + (["style"] if c == 0 else []) for c in range(ncols)]


def test_the_profile_ends_past_the_best_run_and_a_crowd_keeps_only_the_baselines_band():
    from matplotlib.colors import to_hex

    from harness.report.profile import profile_figure

    agents = ["sac", "td3", "ddpg", "sac-fixed.alpha-0.01", "sac-fixed.alpha-0.1"]
    values = pd.DataFrame([{"agent": a, "task": t, "seed": s, "step": 1, "return": 100.0 * (k + 1) * (1 + s / 10)}
                           for k, a in enumerate(agents) for t in ("cheetah-run", "walker-run") for s in range(3)])
    best = values["return"].max() / 1000
    st = Style(palette(agents), "ci", "task", OURS, baseline="sac")
    fig = profile_figure(values, dmc_norm(values), 0, 50, st)
    ax = fig.axes[0]
    assert best < ax.get_xlim()[1] <= best + 0.1
    (band,) = ax.collections
    assert to_hex(band.get_facecolor()[0][:3]) == to_hex(st.color("sac"))
    widths = {to_hex(line.get_color()): line.get_linewidth() for line in ax.lines}
    assert widths[to_hex(st.color("sac"))] == max(widths.values()) > min(widths.values())
    few = profile_figure(values[values["agent"].isin(agents[:3])], dmc_norm(values), 0, 50, st)
    assert len(few.axes[0].collections) == 3
    # --baseline td3: td3 is the one drawn heavy, with the one band
    other = profile_figure(values, dmc_norm(values), 0, 50, Style(palette(agents), "ci", "task", OURS, baseline="td3"))
    (band,) = other.axes[0].collections
    assert to_hex(band.get_facecolor()[0][:3]) == to_hex(st.color("td3"))


def test_the_overestimation_figure_draws_the_baseline_heavy_and_alone_with_its_band():
    from harness.report.overestimation import overestimation_figure

    agents = ["sac", "sac-fixed.alpha-0.001", "sac-fixed.alpha-0.01", "sac-fixed.alpha-0.1", "sac-fixed.alpha-0.3"]
    values = pd.DataFrame([{"agent": a, "task": "walker-run", "seed": s, "step": step, "episode": 0,
                            "q_initial": k + s + step, "soft_return": k - s + step}
                           for k, a in enumerate(agents) for s in range(3) for step in (0, 10, 20)])
    scores = values.rename(columns={"q_initial": "return"})[["agent", "task", "seed", "step", "return"]]
    st = Style(palette(agents), "ci", "task", OURS, baseline="sac")
    fig = overestimation_figure(scores, values, set(agents), st)
    ax = next(ax for ax in fig.axes if ax.lines)
    heavy = [line for line in ax.lines if line.get_color() == st.color("sac")]
    assert len(heavy) == 2 and all(line.get_linewidth() > 2 * other.get_linewidth()
                                   for line in heavy for other in ax.lines if other not in heavy)
    assert len(ax.collections) == 2  # sac's bands around its Q and around its return, no other agent's
    assert "band of sac alone" in fig._suptitle.get_text()


def test_the_pairs_caption_says_how_many_intervals_chance_alone_leaves_off_0():
    from harness.report.pairs import lines

    row = {"task": "walker-run", "agent": "a", "other": "b", "step": 100, "n_agent": 5, "n_other": 5,
           **dict.fromkeys(["iqm_agent", "iqm_agent_low", "iqm_agent_high", "iqm_other", "iqm_other_low",
                            "iqm_other_high", "mean_diff", "diff_low", "diff_high", "probability", "p_low",
                            "p_high"], 0.5)}
    text = "\n".join(lines(pd.DataFrame([row] * 5)))
    assert "about 0.25 of its A − B intervals would still leave out 0 by chance alone" in text


def compared(out: Path, table: str) -> set[tuple[str, str]]:
    pairs = pd.read_csv(out / "tables" / f"{table}.csv")
    return set(zip(pairs["agent"], pairs["other"]))


@pytest.mark.parametrize("args, pairs", [
    ([], {("sac", "td3")}),  # sac, where the report has it
    (["--baseline", "td3"], {("td3", "sac")}),
    (["--pair", "td3:sac", "--pair", "sac:td3"], {("td3", "sac"), ("sac", "td3")}),
])
def test_the_baseline_and_the_pairs_compared_are_the_users_to_name(suite, tmp_path, monkeypatch, args, pairs):
    out = tmp_path / "report"
    assert cli_main(monkeypatch, "report", str(suite), "--out", str(out), "--reps", "20", *args) == 0
    assert compared(out, "probability_of_improvement") == compared(out, "pairs") == pairs


@pytest.mark.parametrize("args, said", [
    (["--baseline", "ppo"], "--baseline: no agent ppo in this report (agents: sac, td3)"),
    (["--pair", "sac:ppo"], "--pair sac:ppo: no agent ppo in this report"),
    (["--pair", "sac:sac"], "--pair sac:sac compares an agent with itself"),
    (["--pair", "sac"], "--pair takes A:B"),
    (["--pair", "sac:td3", "--pair", "sac:td3"], "--pair sac:td3 is given more than once"),
    (["--baseline", "td3", "--pair", "sac:td3"], "give --baseline or --pair, not both"),
])
def test_a_baseline_or_pair_the_report_cannot_compare_is_one_line(suite, tmp_path, monkeypatch, capsys, args, said):
    assert cli_main(monkeypatch, "report", str(suite), "--out", str(tmp_path / "report"), *args) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"harness: error: {said}") and err.count("\n") == 1
    assert not (tmp_path / "report").exists()


def test_aggregates_pool_only_the_tasks_every_agent_has_and_say_so(suite, tmp_path):
    import shutil

    results = tmp_path / SUITE
    shutil.copytree(suite, results)
    shutil.rmtree(results / "runs" / "agent=td3" / "task=reacher-easy")
    out = tmp_path / "report"
    text = report.write_report(results, out, reps=20).read_text()
    agg = pd.read_csv(out / "tables" / "aggregates.csv")
    assert set(agg["n_tasks"]) == {1}  # sac's reacher-easy is left out: td3 has none
    sac = agg[(agg["budget"] == "final") & (agg["agent"] == "sac") & (agg["metric"] == "mean")].iloc[0]
    assert sac["value"] == pytest.approx(np.mean([800.5, 810.5, 820.5, 900.5]) / 1000)  # cartpole-swingup alone
    note = "Pooled over the 1 task every agent has (cartpole-swingup); left out: reacher-easy."
    assert text.count(note) == 3  # the aggregates, the sample efficiency curve and the performance profile


def test_agents_that_share_no_task_each_pool_their_own():
    from harness.report.pooling import shared_tasks

    scores = pd.DataFrame({"agent": ["sac", "sac", "td3"], "task": ["cartpole-swingup", "walker-run", "cheetah-run"],
                           "return": [1.0, 2.0, 3.0]})
    pooled = shared_tasks(scores)
    assert pooled.scores.equals(scores)
    assert pooled.note == ("The agents share no task, so each pools its own tasks (sac: cartpole-swingup, walker-run; "
                           "td3: cheetah-run).")
    assert shared_tasks(scores[scores["agent"] == "sac"]).note == ""


def test_any_train_column_is_drawn_over_steps(suite, tmp_path, monkeypatch, capsys):
    out = tmp_path / "report"
    assert cli_main(monkeypatch, "report", str(suite), "--out", str(out), "--reps", "20",
                    "--plot-train", "alpha", "--plot-train", "steps_per_s") == 0
    text = (out / "report.md").read_text()
    assert "## Training metrics" in text and "### alpha" in text and "### steps_per_s" in text
    assert (out / "figures" / "train_alpha.png").is_file() and (out / "figures" / "train_steps_per_s.svg").is_file()
    assert cli_main(monkeypatch, "report", str(suite), "--out", str(out), "--plot-train", "spread") == 2
    err = capsys.readouterr().err
    assert err.startswith("harness: error: --plot-train: no values of 'spread' in the runs' train.parquet (columns "
                          "with values: return, length, alpha, entropy, steps_per_s)") and err.count("\n") == 1


def test_a_train_column_of_one_episode_is_drawn_as_a_point():
    from harness.report.train_columns import column_figure

    train = pd.DataFrame({"agent": ["sac", "sac"], "task": ["cartpole-swingup"] * 2, "seed": [0, 1], "step": [100, 100],
                          "spread": [0.5, 0.7]})
    fig = column_figure(train, "spread", Style(palette(["sac"]), "ci", "task", OURS))
    (line,) = [line for line in fig.axes[0].get_lines() if len(line.get_xdata()) == 1]
    assert line.get_marker() == "o" and line.get_ydata()[0] == pytest.approx(0.6)
