"""Scores across tasks: each task's anchors (DMC by episode length, Gymnasium by published anchors or a
run's declared return scale), the tasks left out and why, and published Gymnasium rows held against
our version with theirs shown."""

from pathlib import Path

import pandas as pd
import pytest

from harness import reference, report, runstate, store
from harness.report.merge import read_runs
from harness.report.normalisation import normalisation, shipped
from harness.report.performance import published_at

SUITE = "mix"
STEPS = [0, 50_000, 100_000]
# The final return of each task's seeds (two evaluation episodes each, +0 and +1): cheetah-run a DMC
# task, Hopper with published anchors, Humanoid without, Cliff of one's own declaring its scale.
FINAL = {"cheetah-run": 500.0, "gym:Hopper-v5": 1000.0, "gym:Humanoid-v5": 4000.0, "gym:my_envs:Cliff-v0": 30.0}
DECLARED = {"gym:my_envs:Cliff-v0": [0.0, 60.0]}


def make_folder(root: Path, final: dict[str, float] = FINAL) -> Path:
    """sac on each task, 2 seeds, done at 100k; the return rises linearly to `final` (+ seed, + episode)."""
    for task, top in final.items():
        for seed in range(2):
            run = store.run_dir(root, SUITE, "sac", task, seed)
            meta = {"agent": "sac", "task": task, "seed": seed,
                    "config": {"steps": 100_000, "eval_episodes": 2, "action_repeat": 1, "episode_steps": 1000},
                    "protocol": {"eval_episodes": 2, "eval_policy": "deterministic"},
                    "return_scale": DECLARED.get(task)}
            store.write_json(run / "config.json", meta)
            evals = [{"agent": "sac", "task": task, "seed": seed, "step": step, "episode": ep,
                      "return": top * step / STEPS[-1] + seed + ep, "discounted_return": 0.0, "q_initial": 0.0,
                      "wall_time_s": 1.0} for step in STEPS for ep in range(2)]
            store.write_rows(run / "evals.parquet", evals, store.EVAL_SCHEMA)
            runstate.finish(run, STEPS[-1], None)
    return root / SUITE


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    folder = make_folder(tmp_path_factory.mktemp("results"))
    out = tmp_path_factory.mktemp("report")
    report.write_report(folder, out, reps=50)
    return folder, out


def test_each_task_is_normalised_by_its_stated_anchors(made):
    folder, _ = made
    norm = normalisation(read_runs(folder))
    hopper = shipped().loc["gym:Hopper"]
    assert (norm.anchors["cheetah-run"].low, norm.anchors["cheetah-run"].high) == (0.0, 1000.0)
    assert (norm.anchors["gym:Hopper-v5"].low, norm.anchors["gym:Hopper-v5"].high) == (hopper["low"], hopper["high"])
    assert (norm.anchors["gym:my_envs:Cliff-v0"].low, norm.anchors["gym:my_envs:Cliff-v0"].high) == (0.0, 60.0)
    assert "declared by the run" in norm.anchors["gym:my_envs:Cliff-v0"].kind
    assert "D4RL random" in norm.anchors["gym:Hopper-v5"].kind and "v1" in norm.anchors["gym:Hopper-v5"].kind
    assert list(norm.left_out) == ["gym:Humanoid-v5"]


def test_the_aggregates_take_the_anchored_scores_and_name_the_anchors_and_what_they_left_out(made):
    _, out = made
    agg = pd.read_csv(out / "tables" / "aggregates.csv")
    mean = agg[(agg["budget"] == "final") & (agg["metric"] == "mean")].iloc[0]
    hopper = shipped().loc["gym:Hopper"]
    # each task's mean over its 2 seeds × 2 episodes is final + 1
    expected = [(FINAL["cheetah-run"] + 1) / 1000,
                (FINAL["gym:Hopper-v5"] + 1 - hopper["low"]) / (hopper["high"] - hopper["low"]),
                (FINAL["gym:my_envs:Cliff-v0"] + 1) / 60]
    assert mean["value"] == pytest.approx(sum(expected) / 3)
    assert mean["n_tasks"] == 3
    text = " ".join((out / "report.md").read_text().replace("\\[", "[").replace("\\]", "]").split())
    assert "return / 1000 (DMC: rewards in [0, 1] per step)" in text
    assert "(return − D4RL random) / (TD3 paper's TD3 at 1M on v1 − D4RL random)" in text
    assert "(return − low) / (high − low) declared by the run" in text
    assert ("Left out of every aggregate: gym:Humanoid-v5 (no published anchors, and its runs declare no "
            "return scale)") in text


def test_dmc_scores_are_return_over_the_episode_length():
    runs = pd.DataFrame({"task": ["cheetah-run", "walker-run", "walker-run"], "episode_steps": [1000, 500, 500],
                         "return_scale": [None, None, None]})
    norm = normalisation(runs)
    assert norm.scores("cheetah-run", pd.Series([250.0]).to_numpy()).tolist() == [0.25]
    assert norm.scores("walker-run", pd.Series([250.0]).to_numpy()).tolist() == [0.5]
    assert norm.bounded({"cheetah-run", "walker-run"})


def test_a_forged_or_disputed_declared_scale_leaves_the_task_out():
    runs = pd.DataFrame({"task": ["gym:a-v0", "gym:b-v0", "gym:b-v0"], "episode_steps": [1000] * 3,
                         "return_scale": ["[5, 1]", "[0, 1]", "[0, 2]"]})
    norm = normalisation(runs)
    assert not norm.anchors and set(norm.left_out) == {"gym:a-v0", "gym:b-v0"}


def test_published_gymnasium_rows_load_with_their_versions_and_are_flagged_against_ours():
    refs = reference.load()
    gym = refs[refs["task"].str.startswith("gym:")]
    assert {"gym:Hopper-v1", "gym:Hopper-v3"} <= set(gym["task"])
    assert all(t.rsplit("-", 1)[-1] in lb for t, lb in zip(gym["task"], gym["label"]))  # the label names the version
    held = reference.for_tasks(refs, ["gym:Hopper-v5", "cheetah-run"])
    hopper = held[held["task"] == "gym:Hopper-v5"]
    assert set(hopper["measured_on"]) == {"gym:Hopper-v1", "gym:Hopper-v3"}
    row = hopper[hopper["measured_on"] == "gym:Hopper-v1"].iloc[0]
    assert reference.protocol_differences(row, {k: row[k] for k in reference.PROTOCOL}) == ["measured on v1"]
    dmc = held[held["task"] == "cheetah-run"]
    assert (dmc["measured_on"] == "cheetah-run").all()
    assert len(dmc) == (refs["task"] == "cheetah-run").sum()
    ours = pd.Series({"agent": "td3", "task": "gym:Hopper-v5", "step": 100_000, "mean": 600.0, "std": 50.0,
                      "n_seeds": 5})
    protocol = {"measure": "evaluation", "episodes": "10", "policy": "deterministic", "action_repeat": "1",
                "step_unit": "environment"}
    texts = [p["text"] for p in published_at(held, ours, protocol)]
    assert len(texts) == 2
    assert any(t.startswith("TD3 paper (v1): 659.5") and t.endswith("⚠ protocol: measured on v1") for t in texts)
    assert any(t.startswith("Tianshou (v3): 596.5") and t.endswith("⚠ protocol: measured on v3") for t in texts)
