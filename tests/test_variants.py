"""Variants and sweeps in suites: each is one more agent, with its base and overrides on record."""

import json

import numpy as np
import pandas as pd
import pytest
import scipy.stats

from conftest import cli_main
from harness import store, suite
from harness.errors import UserError

SWEEP = '''
agents = ["sac"]
tasks = ["cartpole-swingup"]
[variant.sac-slow]
base = "sac"
lr = 1e-4
[sweep.alpha]
base = "sac-fixed"
alpha = [0.01, 0.1]
[sweep.grid]
base = "td3"
tau = [0.01, 0.02]
policy_delay = [1, 3]
'''


def write(tmp_path, text: str, name: str = "study.toml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_variants_and_sweeps_are_agents_with_readable_names(tmp_path):
    s = suite.load(write(tmp_path, SWEEP))
    assert s.agents == ["sac", "sac-slow", "sac-fixed.alpha-0.01", "sac-fixed.alpha-0.1",
                        "td3.tau-0.01.policy_delay-1", "td3.tau-0.01.policy_delay-3",
                        "td3.tau-0.02.policy_delay-1", "td3.tau-0.02.policy_delay-3"]
    assert s.sweeps["alpha"] == ["sac-fixed.alpha-0.01", "sac-fixed.alpha-0.1"]
    cfg = s.config("sac-fixed.alpha-0.01", "cartpole-swingup")
    assert (cfg["alpha"], cfg["learn_alpha"]) == (0.01, False)  # sac-fixed's own default kept
    assert s.config("sac-slow", "cartpole-swingup")["lr"] == 1e-4
    assert s.config("td3.tau-0.02.policy_delay-3", "cartpole-swingup")["policy_delay"] == 3
    assert s.config("sac-fixed.alpha-0.1", "cartpole-swingup", {"alpha": 0.5})["alpha"] == 0.5  # --set wins
    assert s.base("sac-fixed.alpha-0.1") == "sac-fixed" and s.base("sac") == "sac"
    for name in s.agents:
        assert store.RUN_PARTS.fullmatch(f"agent={name}/task=cartpole-swingup/seed=0")


@pytest.mark.parametrize("text, message", [
    ('[variant.x]\nbase = "sac"\nlrr = 1\n', "did you mean lr"),
    ('[variant.x]\nbase = "sac"\ngamma = 2\n', r"gamma must be in \[0, 1\)"),
    ('[variant.x]\nlr = 1\n', "base must name an agent"),
    ('[variant.x]\nbase = "sacc"\n', "did you mean sac"),
    ('[variant.sac]\nbase = "td3"\n', "'sac' is already an agent"),
    ('[variant."a/b"]\nbase = "sac"\n', "must be letters, digits"),
    ('[sweep.a]\nbase = "sac-fixed"\nalpha = []\n', "alpha must be a non-empty list"),
    ('[sweep.a]\nbase = "sac-fixed"\nalpha = 0.1\n', "alpha must be a non-empty list"),
    ('[sweep.a]\nbase = "sac-fixed"\n', "at least one key"),
    ('[sweep.a]\nbase = "sac-fixed"\nalpha = [0.1, 0.1]\n', "lists a value twice"),
    ('[sweep.a]\nbase = "sac-fixed"\nalpha = [0.1, -1.0]\n', r"alpha must be in \(0, 10000\], got -1.0"),
    ('[sweep.a]\nbase = "sac-fixed"\nalphaa = [0.1]\n', "did you mean alpha"),
])
def test_bad_variants_and_sweeps_are_one_line_errors(tmp_path, text, message):
    with pytest.raises(UserError, match=message) as e:
        suite.load(write(tmp_path, 'tasks = ["cartpole-swingup"]\n' + text))
    assert "\n" not in str(e.value)


def test_a_sweep_trains_records_and_reports_as_agents(tmp_path, monkeypatch, capsys):
    path = write(tmp_path, 'tasks = ["cartpole-swingup"]\n[sweep.alpha]\nbase = "sac-fixed"\nalpha = [0.01, 0.1]\n')
    out = tmp_path / "results"
    args = ["run", "--suite", path, "--seeds", "1", "--steps", "200", "--out", str(out), "--workers", "1",
            "--set", "eval_every=100", "--set", "init_steps=100", "--set", "episode_steps=50", "--set", "hidden=16",
            "--set", "batch_size=16", "--set", "eval_episodes=1", "--set", "value_episodes=1"]
    assert cli_main(monkeypatch, *args, "--agents", "sac-fixed.alpha-0.1") == 0
    run = store.run_dir(out, "study", "sac-fixed.alpha-0.1", "cartpole-swingup", 0)
    meta = json.loads((run / "config.json").read_text())
    assert (meta["agent"], meta["base_agent"], meta["overrides"]) == ("sac-fixed.alpha-0.1", "sac-fixed", {"alpha": 0.1})
    assert meta["config"]["alpha"] == 0.1
    assert len(pd.read_parquet(run / "values.parquet")) == 3  # a SAC variant's critic is soft, measured as such
    assert cli_main(monkeypatch, "record", str(out / "study"), "--agent", "sac-fixed.alpha-0.1",
                "--task", "cartpole-swingup") == 0
    assert (run / "rollouts" / "step_200.rrd").exists()
    from harness.report.merge import read_runs
    runs = read_runs(out / "study")
    assert list(runs["agent"]) == ["sac-fixed.alpha-0.1"] and list(runs["base_agent"]) == ["sac-fixed"]
    capsys.readouterr()
    assert cli_main(monkeypatch, *args, "--agents", "sac-fixed.alpha-0.3") == 2
    assert "unknown agent 'sac-fixed.alpha-0.3'; did you mean sac-fixed.alpha-0.1" in capsys.readouterr().err


def test_the_alpha_study_spans_two_decades_around_where_learned_alpha_ends():
    s = suite.load("alpha")
    alphas = sorted(s.config(a, "walker-run")["alpha"] for a in s.sweeps["alpha"])
    assert len(alphas) >= 5 and alphas[0] <= 0.003 / 3 and alphas[-1] >= 0.014 * 10
    assert "sac" in s.agents and all(s.base(a) == "sac-fixed" for a in s.sweeps["alpha"])


def test_list_shows_each_suites_variants(monkeypatch, capsys):
    assert cli_main(monkeypatch, "list") == 0
    assert "sac-fixed.alpha-0.001: sac-fixed with alpha = 0.001" in capsys.readouterr().out


TINY = {"steps": 200, "eval_every": 100, "eval_episodes": 1, "episode_steps": 50, "init_steps": 100,
        "batch_size": 16, "hidden": 16, "record": False, "value_episodes": 0, "precision": "fp32"}


@pytest.fixture(scope="module")
def two_folders(tmp_path_factory):
    """An alpha sweep of sac-fixed in one results folder, learned-alpha sac in another."""
    from harness.loop import GroupSpec, train_group

    root = tmp_path_factory.mktemp("study")
    path = write(root, 'tasks = ["cartpole-swingup"]\nagents = ["sac"]\n'
                       '[sweep.alpha]\nbase = "sac-fixed"\nalpha = [0.01, 0.1, 1.0]\n')
    s = suite.load(path)
    for agent in s.agents:
        out = root / ("learned" if agent == "sac" else "sweep")
        train_group(GroupSpec("study", agent, "cartpole-swingup", [0, 1], s.config(agent, "cartpole-swingup", TINY),
                              out, base=s.base(agent) if agent != "sac" else "", overrides=s.overrides(agent)),
                    lambda p: None)
    return root


@pytest.mark.parametrize("unevaluated, drawn", [(["1"], "`sac-fixed` at 2 values of alpha (0.01, 0.1)"),
                                               (["0.1", "1"], None)])
def test_a_sweep_member_without_evaluations_is_left_off_its_figure(two_folders, tmp_path, unevaluated, drawn):
    """Members whose runs have started but written no evaluation yet: the others are drawn if two
    remain, and with fewer the report has no sensitivity section (it had crashed on no tasks)."""
    import shutil

    from harness import report

    sweep = tmp_path / "sweep" / "study"
    shutil.copytree(two_folders / "sweep" / "study", sweep)
    for value in unevaluated:
        for seed in (0, 1):
            run = store.run_dir(sweep.parent, "study", f"sac-fixed.alpha-{value}", "cartpole-swingup", seed)
            for kind in store.SCHEMAS:
                (run / f"{kind}.parquet").unlink(missing_ok=True)
    out = tmp_path / "report"
    report.write_report([sweep, two_folders / "learned" / "study"], out, reps=20)
    text = (out / "report.md").read_text()
    assert ("## Sensitivity to alpha" in text) is (drawn is not None)
    if drawn:
        assert drawn in text


def test_one_report_over_two_folders_with_a_sensitivity_figure(two_folders, tmp_path):
    from harness import report

    out = tmp_path / "report"
    report.write_report([two_folders / "sweep" / "study", two_folders / "learned" / "study"], out, reps=50)
    text = (out / "report.md").read_text()
    assert "## Sensitivity to alpha" in text and "`sac-fixed` at 3 values of alpha (0.01, 0.1, 1)" in text
    assert (out / "figures" / "sensitivity_alpha.png").stat().st_size > 5_000
    table = pd.read_csv(out / "tables" / "sensitivity_alpha.csv")
    swept = table[table["agent"] != "sac"]
    assert sorted(swept["alpha"].unique()) == [0.01, 0.1, 1.0] and set(swept["n_seeds"]) == {2}
    counts = pd.read_csv(out / "tables" / "sensitivity_alpha.csv", dtype=str).dropna(subset="n_pairs")
    assert len(counts) and counts["n_pairs"].str.isdigit().all() and counts["same_sign"].str.isdigit().all()
    assert set(table.loc[table["agent"] == "sac", "measure"]) == {
        "final evaluation", "mean of last 3", "final alpha, geometric mean over seeds"}
    runs = pd.read_csv(out / "tables" / "runs.csv")
    assert sorted(runs["agent"].unique()) == ["sac", "sac-fixed.alpha-0.01", "sac-fixed.alpha-0.1", "sac-fixed.alpha-1"]


def test_the_same_runs_with_another_configuration_in_two_folders_are_arms_of_their_own(two_folders, tmp_path):
    import shutil

    from harness import report

    other = tmp_path / "other" / "study"
    shutil.copytree(two_folders / "learned" / "study", other)
    for seed in (0, 1):
        path = store.run_dir(tmp_path / "other", "study", "sac", "cartpole-swingup", seed) / "config.json"
        meta = json.loads(path.read_text())
        meta["config"]["lr"], meta["config_hash"] = 0.001, "changed"
        path.write_text(json.dumps(meta))
    out = tmp_path / "r"
    report.write_report([two_folders / "learned" / "study", other], out, reps=20)
    arms = ["sac.lr-0.0003", "sac.lr-0.001"]  # named as a sweep of lr would name them
    runs = pd.read_csv(out / "tables" / "runs.csv")
    assert sorted(runs["agent"]) == sorted(arms * 2) and set(runs["base_agent"]) == {"sac"}
    assert sorted(runs["overrides"].unique()) == ['{"lr": 0.0003}', '{"lr": 0.001}']
    perf = pd.read_csv(out / "tables" / "performance.csv")
    assert sorted(perf["agent"]) == arms and set(perf["n_seeds"]) == {2}  # each arm's own two seeds
    text = (out / "report.md").read_text()
    assert "each setting is an agent of its own here (`sac.lr-0.0003`, `sac.lr-0.001`), never mixed with another; each is compared with the numbers published for `sac`" in text
    poi = pd.read_csv(out / "tables" / "probability_of_improvement.csv")
    assert set(zip(poi["agent"], poi["other"])) == {tuple(arms)}  # the arms against each other, no `sac` left
    assert "The table makes 1 comparison (1 pair, 1 budget;" in text
    pairs = pd.read_csv(out / "tables" / "pairs.csv")
    assert list(zip(pairs["task"], pairs["agent"], pairs["other"], pairs["n_agent"], pairs["n_other"])) == [
        ("cartpole-swingup", *arms, 2, 2)]
    assert "### Each pair, task by task" in text and "The table makes 1 comparison:" in text


def test_report_keeps_only_the_agents_asked_for(two_folders, tmp_path, monkeypatch, capsys):
    folders = [str(two_folders / "sweep" / "study"), str(two_folders / "learned" / "study")]
    out = tmp_path / "only-sac"
    assert cli_main(monkeypatch, "report", *folders, "--agents", "sac", "--out", str(out), "--reps", "20") == 0
    assert set(pd.read_csv(out / "tables" / "runs.csv")["agent"]) == {"sac"}
    assert cli_main(monkeypatch, "report", *folders, "--agents", "sac,td3", "--out", str(out)) == 2
    err = capsys.readouterr().err
    assert "--agents: no runs of td3 in" in err and "Traceback" not in err


def test_a_run_not_started_in_one_folder_is_not_an_arm(two_folders, tmp_path):
    import shutil

    from harness import runstate
    from harness.report.merge import merge

    other = tmp_path / "other" / "study"
    shutil.copytree(two_folders / "learned" / "study", other)
    changed = store.run_dir(tmp_path / "other", "study", "sac", "cartpole-swingup", 0)
    meta = json.loads((changed / "config.json").read_text())
    meta["config"]["lr"], meta["config_hash"] = 0.001, "changed"
    (changed / "config.json").write_text(json.dumps(meta))
    pending = store.run_dir(tmp_path / "other", "study", "sac", "cartpole-swingup", 1)
    shutil.rmtree(pending)
    pending.mkdir()
    runstate.queue(pending)
    runs, _, _ = merge([two_folders / "learned" / "study", other])
    assert sorted(runs["agent"]) == ["sac.lr-0.0003", "sac.lr-0.0003", "sac.lr-0.001"]


def test_a_sweep_is_read_where_every_member_and_learned_alpha_have_reached():
    """One member two evaluations behind: every point of its task, and sac's band, are read at its
    step, from the same seeds for both measures; learned alpha is sac's alpha at that step."""
    from harness.report.sensitivity import sensitivity, sensitivity_rows
    from harness.report.style import Style, palette

    members = {"sac-fixed.alpha-0.01": 0.01, "sac-fixed.alpha-0.1": 0.1}
    rows, train = [], []
    for agent, last in (("sac", 50), ("sac-fixed.alpha-0.01", 50), ("sac-fixed.alpha-0.1", 30)):
        for seed in range(3):
            for step in range(0, last + 1, 10):
                rows.append({"agent": agent, "task": "t", "seed": seed, "step": step, "return": step + 100 * seed})
            if agent == "sac":
                train += [{"agent": agent, "task": "t", "seed": seed, "step": step, "alpha": 0.01 * (seed + 1) * step}
                          for step in (25, 35, 45)]
    style = Style(palette(["sac", *members], {("sac-fixed", "alpha"): members}), "ci", "task",
                  {"episodes": "1", "policy": "deterministic"})
    _, table = sensitivity(pd.DataFrame(rows), pd.DataFrame(train), members, "alpha", style)
    assert set(table["step"]) == {30}
    final = table[table["measure"] == "final evaluation"].set_index("agent")
    assert final.at["sac", "mean"] == final.at["sac-fixed.alpha-0.1", "mean"] == 30 + 100  # seeds 0-2 at step 30
    last3 = table[table["measure"] == "mean of last 3"].set_index("agent")
    assert last3.at["sac", "mean"] == 20 + 100 and last3.at["sac", "n_seeds"] == 3  # steps 10, 20, 30
    assert final.at["sac-fixed.alpha-0.01", "minus_sac"] == 0.0
    alpha = table[table["measure"] == "final alpha, geometric mean over seeds"].iloc[0]
    ends = np.array([0.25, 0.50, 0.75])  # each seed's alpha at step 25, the last at or before 30
    assert alpha["alpha"] == pytest.approx(np.exp(np.log(ends).mean()))
    assert (alpha["lo"], alpha["hi"]) == (0.25, 0.75)
    # Each member's distance from it in decades, in the table and in report.md's rows.
    assert final.at["sac-fixed.alpha-0.1", "decades_from_learned"] == pytest.approx(np.log10(0.1 / alpha["alpha"]))
    text = "\n".join(sensitivity_rows(table, "alpha"))
    assert "| decades from learned α |" in text and f"| t | 0.01 | {np.log10(0.01 / alpha['alpha']):+.2f} | 30 |" in text


def one_alpha_against_sac(fixed: list[float]):
    """The sensitivity figure and table of `sac-fixed` at α = 0.01 against `sac` returning 100, 300
    and 500 on seeds 0, 1, 2 of one task, one evaluation each; and the member's final row."""
    from harness.report.sensitivity import sensitivity
    from harness.report.style import Style, palette

    members = {"sac-fixed.alpha-0.01": 0.01}
    returns = {"sac": [100.0, 300.0, 500.0], "sac-fixed.alpha-0.01": fixed}
    rows = [{"agent": agent, "task": "t", "seed": seed, "step": 10, "return": r}
            for agent, rs in returns.items() for seed, r in enumerate(rs)]
    style = Style(palette(["sac", *members], {("sac-fixed", "alpha"): members}), "ci", "task",
                  {"episodes": "1", "policy": "deterministic"})
    fig, table = sensitivity(pd.DataFrame(rows), pd.DataFrame(columns=["agent", "task", "seed", "step", "alpha"]),
                             members, "alpha", style)
    return fig, table, table[(table["measure"] == "final evaluation") & (table["agent"] != "sac")].iloc[0]


@pytest.mark.parametrize("fixed, agree", [([105.0, 290.0, 470.0], 2), ([100.0, 300.0, 500.0], 0)])
def test_the_sensitivity_table_counts_the_seeds_that_share_the_mean_differences_sign(fixed, agree):
    _, _, row = one_alpha_against_sac(fixed)  # differences +5, -10, -30; then none at all
    assert row["same_sign"] == agree


def test_each_member_is_set_against_learned_alpha_seed_by_seed_as_well():
    """Three seeds whose runs under both settings move together (a seed's shared streams): the
    paired interval is that of the per-seed differences, narrower than Welch's, and the report
    lists it beside Welch's with the count of comparisons."""
    from harness.report.sensitivity import sensitivity_rows

    fig, table, row = one_alpha_against_sac([90.0, 280.0, 470.0])  # differences -10, -20, -30
    half = scipy.stats.t.ppf(0.975, 2) * 10 / np.sqrt(3)  # the differences' std is 10
    assert (row["minus_sac"], row["n_pairs"]) == (-20.0, 3)
    assert (row["paired_lo"], row["paired_hi"]) == pytest.approx((-20 - half, -20 + half))
    assert row["diff_hi"] - row["diff_lo"] > 10 * (row["paired_hi"] - row["paired_lo"])
    assert row["pair_correlation"] == pytest.approx(1.0, abs=0.01)
    assert row["by_seed"] == "-10.0 -20.0 -30.0" and row["same_sign"] == 3  # seeds 0, 1, 2
    text = "\n".join(sensitivity_rows(table, "alpha"))
    assert "| -20.0 [" in text and "| -10.0 -20.0 -30.0 (3/3) |" in text
    assert "| t | 0.01 | 10 | 3 | 280.0 | -20.0 |" in text and "(3, r = 1.00)" in text
    # Three seeds that all agree are still too few to show a difference of 20 (t with 2 degrees of freedom).
    reads = f"matches (half-width {half:.1f})"
    assert f"| -10.0 -20.0 -30.0 (3/3) | {reads} |" in text and row["reading"] == reads
    assert "The table makes 1 comparison:" in text
    # The figure's lower row draws that difference with the paired interval, against a line at 0.
    below = next(ax for ax in fig.axes if ax.get_ylabel() == "fixed α − sac (return)")
    (bar,) = below.containers
    assert bar.lines[0].get_ydata().tolist() == [-20.0]
    (segment,) = bar.lines[2][0].get_segments()
    assert sorted(segment[:, 1]) == pytest.approx([-20 - half, -20 + half])


@pytest.mark.parametrize("paired, welch, agree, pairs, expected", [
    ((-30.0, -10.0), (-50.0, 10.0), 5, 5, "lower (paired)"),
    ((10.0, 30.0), (-50.0, 60.0), 4, 5, "higher (paired)"),  # four of five is enough
    ((-30.0, -10.0), (-50.0, -1.0), 3, 5, "lower (Welch; the seeds disagree)"),
    ((-30.0, -10.0), (-50.0, 10.0), 3, 5, "not shown (the seeds disagree; Welch holds 0)"),
    ((-30.0, -10.0), (-50.0, 10.0), 3, 4, "not shown (the seeds disagree; Welch holds 0)"),  # a seed missing
    ((-10.0, 20.0), (-90.0, -5.0), 5, 5, "matches (half-width 15.0)"),  # the paired interval comes first
    ((np.nan, np.nan), (-90.0, -5.0), 1, 1, "-"),
])
def test_each_row_is_read_by_the_alpha_studys_rule(paired, welch, agree, pairs, expected):
    """reports/alpha-100k/README.md's plan: the paired interval decides where at least four fifths of
    the pairs share its sign, Welch's where fewer do; a paired interval holding 0 is a match."""
    from harness.report.sensitivity import reading

    row = pd.Series({"paired_lo": paired[0], "paired_hi": paired[1], "diff_lo": welch[0], "diff_hi": welch[1],
                     "same_sign": agree, "n_pairs": pairs})
    assert reading(row) == expected


def test_a_seed_missing_on_one_side_leaves_the_paired_interval_centred_on_the_pairs():
    """sac has seeds 0-2, the member 0-1 (differences -10, -20): the difference of means (-115 here)
    is not the paired interval's centre, and the figure draws the pairs' mean with it. A second task
    whose reference has not run yet has no difference to draw, and no row in the table."""
    from harness.report.sensitivity import sensitivity, sensitivity_rows
    from harness.report.style import Style, palette

    members = {"sac-fixed.alpha-0.01": 0.01}
    returns = {("sac", "t"): [100.0, 300.0, 500.0], ("sac-fixed.alpha-0.01", "t"): [90.0, 280.0],
               ("sac-fixed.alpha-0.01", "u"): [1.0, 2.0]}
    rows = [{"agent": agent, "task": task, "seed": seed, "step": 10, "return": r}
            for (agent, task), rs in returns.items() for seed, r in enumerate(rs)]
    style = Style(palette(["sac", *members], {("sac-fixed", "alpha"): members}), "ci", "task",
                  {"episodes": "1", "policy": "deterministic"})
    fig, table = sensitivity(pd.DataFrame(rows), pd.DataFrame(columns=["agent", "task", "seed", "step", "alpha"]),
                             members, "alpha", style)
    row = table[(table["measure"] == "final evaluation") & (table["agent"] != "sac") & (table["task"] == "t")].iloc[0]
    half = scipy.stats.t.ppf(0.975, 1) * np.std([-10.0, -20.0], ddof=1) / np.sqrt(2)
    assert (row["minus_sac"], row["paired_mean"], row["n_pairs"]) == (-115.0, -15.0, 2)
    assert (row["paired_lo"], row["paired_hi"]) == pytest.approx((-15 - half, -15 + half))
    below = [ax for ax in fig.axes if ax.get_ylabel() == "fixed α − sac (return)"]
    (bar,) = below[0].containers
    assert bar.lines[0].get_ydata().tolist() == [-15.0] and not below[1].containers
    text = "\n".join(sensitivity_rows(table, "alpha"))
    assert "| t | 0.01 |" in text and "| u |" not in text and "The table makes 1 comparison:" in text


def test_a_sweep_value_that_is_no_finite_number_is_no_sweep_member():
    # A results folder from elsewhere may hold NaN or Infinity (json reads both): on the log axis
    # they stopped the report with a traceback.
    from harness.report.merge import sweeps

    runs = pd.DataFrame({"agent": ["sac-fixed.alpha-0.01", "sac-fixed.alpha-0.1", "sac-fixed.alpha-x", "sac-fixed.alpha-y"],
                         "base_agent": "sac-fixed",
                         "overrides": ['{"alpha": 0.01}', '{"alpha": 0.1}', '{"alpha": Infinity}', '{"alpha": NaN}']})
    assert sweeps(runs) == {("sac-fixed", "alpha", ""): {"sac-fixed.alpha-0.01": 0.01, "sac-fixed.alpha-0.1": 0.1}}


GRID = {f"sac-fixed.alpha-{a:g}.tau-{t:g}": {"alpha": a, "tau": t} for a in (0.01, 0.1) for t in (0.005, 0.01)}


def test_a_grid_is_one_sweep_per_key_and_setting_of_the_others_each_member_its_own_colour():
    from harness.report.merge import sweeps
    from harness.report.style import palette

    runs = pd.DataFrame({"agent": list(GRID), "base_agent": "sac-fixed",
                         "overrides": [json.dumps(o, sort_keys=True) for o in GRID.values()]})
    found = sweeps(runs)
    assert found == {
        ("sac-fixed", "alpha", "tau = 0.005"): {"sac-fixed.alpha-0.01.tau-0.005": 0.01, "sac-fixed.alpha-0.1.tau-0.005": 0.1},
        ("sac-fixed", "alpha", "tau = 0.01"): {"sac-fixed.alpha-0.01.tau-0.01": 0.01, "sac-fixed.alpha-0.1.tau-0.01": 0.1},
        ("sac-fixed", "tau", "alpha = 0.01"): {"sac-fixed.alpha-0.01.tau-0.005": 0.005, "sac-fixed.alpha-0.01.tau-0.01": 0.01},
        ("sac-fixed", "tau", "alpha = 0.1"): {"sac-fixed.alpha-0.1.tau-0.005": 0.005, "sac-fixed.alpha-0.1.tau-0.01": 0.01}}
    # Coloured per sweep, the two members at the low end of each slice would share a colour.
    colors = palette(["sac", *GRID], found)
    assert len({colors[a] for a in GRID}) == 4 and colors["sac"] not in {colors[a] for a in GRID}


def test_a_report_over_a_grid_has_a_sensitivity_section_per_slice_without_a_learned_reference(two_folders, tmp_path):
    import shutil

    from harness import report

    grid = tmp_path / "grid"
    for agent, overrides in GRID.items():
        source = f"sac-fixed.alpha-{overrides['alpha']:g}"
        for seed in (0, 1):
            src = store.run_dir(two_folders / "sweep", "study", source, "cartpole-swingup", seed)
            dst = store.run_dir(grid, "study", agent, "cartpole-swingup", seed)
            shutil.copytree(src, dst, ignore=shutil.ignore_patterns("policy", "rollouts", "lock.json"))
            meta = json.loads((dst / "config.json").read_text())
            meta |= {"agent": agent, "overrides": overrides, "config_hash": agent}
            (dst / "config.json").write_text(json.dumps(meta))
            for kind in store.SCHEMAS:
                if (dst / f"{kind}.parquet").exists():
                    rows = pd.read_parquet(dst / f"{kind}.parquet").assign(agent=agent)
                    store.write_rows(dst / f"{kind}.parquet", rows.to_dict("records"), store.SCHEMAS[kind])
    out = tmp_path / "report"
    report.write_report([grid / "study", two_folders / "learned" / "study"], out, reps=20)
    text = (out / "report.md").read_text()
    for title in ("alpha at tau = 0.005", "alpha at tau = 0.01", "tau at alpha = 0.01", "tau at alpha = 0.1"):
        assert f"## Sensitivity to {title}\n" in text
    table = pd.read_csv(out / "tables" / "sensitivity_alpha_at_tau_0.005.csv")
    assert set(table["agent"]) == {"sac-fixed.alpha-0.01.tau-0.005", "sac-fixed.alpha-0.1.tau-0.005"}
    assert "minus_sac" not in table  # learned-alpha sac ran at the default tau, not at these settings
