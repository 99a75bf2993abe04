"""Trained policies in exports: `harness export` writes each done run's final actor as safetensors,
checked against the run's config.json on load, and `harness record` and `harness evaluate` play
them from the exported folder alone; evaluate replays the run's final evaluation exactly."""

import hashlib
import io
import json
import os
import pickle
import shutil

import pandas as pd
import pytest
import torch
from rerun.chunk import RrdReader
from safetensors import safe_open
from safetensors.torch import save

from conftest import cli_main
from harness import checkpoint, policyfile, scoring, store, suite
from harness.loop import GroupSpec, train_group

TASK = "cartpole-swingup"
RUNS = [(agent, seed) for agent in ("sac", "td3") for seed in (0, 1)]  # conftest's TINY_RUN
FINAL = 400


def one_line_error(capsys, *expected: str) -> str:
    err = capsys.readouterr().err
    assert err.startswith("harness: error:") and err.count("\n") == 1, err
    for text in expected:
        assert text in err, err
    return err


@pytest.fixture(scope="module")
def exported(tiny_run, tmp_path_factory):
    """conftest's tiny run (sac and td3, seeds 0 and 1, 2 evaluation episodes) exported by the command line."""
    out, _ = tiny_run
    dest = tmp_path_factory.mktemp("export") / "smoke-400"
    with pytest.MonkeyPatch.context() as mp:
        assert cli_main(mp, "export", str(out / "smoke"), str(dest)) == 0
    return out / "smoke", dest


def run_of(folder, agent, seed):
    return store.run_in(folder, agent, TASK, seed)


def copy_of(exported, tmp_path):
    shutil.copytree(exported[1], tmp_path / "export")
    return tmp_path / "export"


def test_export_writes_each_runs_final_actor_only_with_its_run_in_the_metadata(exported):
    results, dest = exported
    for agent, seed in RUNS:
        run, copy = run_of(results, agent, seed), run_of(dest, agent, seed)
        assert sorted(p.name for p in (copy / "policy").iterdir()) == [f"step_{FINAL}.safetensors"]
        assert not (copy / "rollouts").exists() and not (dest / "checkpoints").exists()
        with safe_open(copy / "policy" / f"step_{FINAL}.safetensors", framework="pt") as f:
            meta, tensors = f.metadata(), {name: f.get_tensor(name) for name in f.keys()}
        config = store.read_config(run)
        wanted = {"agent": agent, "task": TASK, "seed": str(seed), "step": str(FINAL), "obs_dim": "5", "act_dim": "1",
                  "hidden": "64", "config_hash": config["config_hash"]}
        assert {k: meta[k] for k in wanted} == wanted
        assert meta["sha256"] == policyfile.digest(tensors)
        actor = checkpoint.read_file(store.policy_path(run, FINAL))["actor"]
        assert tensors.keys() == actor.keys() and all(torch.equal(tensors[k], actor[k]) for k in actor)


def test_export_reads_policy_files_as_f43e59b_wrote_them(tiny_run, tmp_path, monkeypatch):
    """The 500k run trains at f43e59b: a policy file is 64 hex digits of its payload's SHA-256, then
    torch.save of the agent's policy_state(lane), {"actor": ..., "critic": ...}."""
    out, _ = tiny_run
    root = tmp_path / "smoke"
    shutil.copytree(run_of(out / "smoke", "sac", 1), run_of(root, "sac", 1))
    path = store.policy_path(run_of(root, "sac", 1), FINAL)
    actor = {k: torch.randn_like(v) for k, v in checkpoint.read_file(path)["actor"].items()}
    critic = checkpoint.read_file(path)["critic"]
    buffer = io.BytesIO()
    torch.save({"actor": actor, "critic": critic}, buffer)
    path.write_bytes(hashlib.sha256(buffer.getvalue()).hexdigest().encode() + buffer.getvalue())

    assert cli_main(monkeypatch, "export", str(root), str(tmp_path / "dest")) == 0
    with safe_open(store.policy_path(run_of(tmp_path / "dest", "sac", 1), FINAL, ".safetensors"), "pt") as f:
        assert all(torch.equal(f.get_tensor(k), actor[k]) for k in actor) and set(f.keys()) == set(actor)


def test_a_policy_that_cannot_be_read_is_left_out_of_the_export_with_a_warning(tiny_run, tmp_path, monkeypatch,
                                                                              capsys):
    out, _ = tiny_run
    root = tmp_path / "smoke"
    for seed in (0, 1):
        shutil.copytree(run_of(out / "smoke", "td3", seed), run_of(root, "td3", seed))
    store.policy_path(run_of(root, "td3", 1), FINAL).write_bytes(b"0" * 64 + b"not a torch payload")
    assert cli_main(monkeypatch, "export", str(root), str(tmp_path / "dest")) == 0
    printed = capsys.readouterr()
    assert "copied 2 done runs" in printed.out and "with 1 final policies" in printed.out
    assert "td3/task=cartpole-swingup/seed=1 is unreadable; its policy is left out of the export" in printed.err
    assert store.policy_steps(run_of(tmp_path / "dest", "td3", 0)) == [FINAL]
    assert store.policy_steps(run_of(tmp_path / "dest", "td3", 1)) == []


def test_exporting_again_keeps_the_final_policy_only(exported, tmp_path, monkeypatch):
    results, dest = exported
    again = copy_of(exported, tmp_path)
    stale = store.policy_path(run_of(again, "td3", 0), 200, ".safetensors")
    shutil.copyfile(store.policy_path(run_of(dest, "td3", 0), FINAL, ".safetensors"), stale)
    assert cli_main(monkeypatch, "export", str(results), str(again)) == 0
    assert not stale.exists() and store.policy_steps(run_of(again, "td3", 0)) == [FINAL]


def test_exporting_again_writes_each_policy_file_with_the_same_bytes(exported, tmp_path, monkeypatch):
    """safetensors orders the metadata at random on each save: a re-export must not churn committed files."""
    results, dest = exported
    for n in range(3):
        assert cli_main(monkeypatch, "export", str(results), str(tmp_path / str(n))) == 0
        for agent, seed in RUNS:
            path = store.policy_path(run_of(tmp_path / str(n), agent, seed), FINAL, ".safetensors")
            assert path.read_bytes() == store.policy_path(run_of(dest, agent, seed), FINAL, ".safetensors").read_bytes()


def test_sorting_the_metadata_keeps_what_safetensors_reads(tmp_path):
    tensors = {"w": torch.randn(3, 2), "b": torch.arange(5, dtype=torch.float64), "n": torch.ones(1, dtype=torch.int8)}
    metadata = {key: f"é{key}" * 3 for key in "qwertyuiop"}
    blob = policyfile.sorted_metadata(save(tensors, metadata=metadata))
    size = int.from_bytes(blob[:8], "little")
    assert size % 8 == 0 and list(json.loads(blob[8:8 + size])["__metadata__"]) == sorted(metadata)
    (tmp_path / "p.safetensors").write_bytes(blob)
    with safe_open(tmp_path / "p.safetensors", framework="pt") as f:
        assert f.metadata() == metadata and set(f.keys()) == set(tensors)
        assert all(torch.equal(f.get_tensor(name), t) for name, t in tensors.items())


def test_evaluate_replays_each_runs_final_evaluation_exactly_from_the_export(exported, tmp_path, monkeypatch,
                                                                            capsys):
    results, dest = exported
    out = tmp_path / "evaluate.parquet"
    assert cli_main(monkeypatch, "evaluate", str(dest), "--episodes", "3", "--out", str(out)) == 0
    assert "2 identical" in capsys.readouterr().out
    rows = pd.read_parquet(out)
    assert len(rows) == len(RUNS) * 3 and rows["q_initial"].isna().all()  # an export holds no critic
    for agent, seed in RUNS:
        mine = rows[(rows["agent"] == agent) & (rows["seed"] == seed)].sort_values("episode")
        own = pd.read_parquet(run_of(results, agent, seed) / "evals.parquet").query(f"step == {FINAL}")
        assert list(mine["step"]) == [FINAL] * 3 and list(mine["episode"]) == [0, 1, 2]
        assert list(mine["return"][:2]) == list(own["return"]) == list(mine["scored_return"][:2])
        assert list(mine["discounted_return"][:2]) == list(own["discounted_return"])
        assert pd.isna(mine["scored_return"].iloc[2])  # the run never played a third episode at its final step
        assert mine["return"].iloc[2] not in list(own["return"])


def test_evaluate_of_a_runs_own_policy_file_also_gives_its_critics_q(exported, tmp_path, monkeypatch):
    results, _ = exported
    out = tmp_path / "own.parquet"
    assert cli_main(monkeypatch, "evaluate", str(results), "--agents", "td3", "--seeds", "1", "--out", str(out)) == 0
    rows = pd.read_parquet(out)
    own = pd.read_parquet(run_of(results, "td3", 1) / "evals.parquet").query(f"step == {FINAL}")
    assert set(rows["agent"]) == {"td3"} and set(rows["seed"]) == {1} and len(rows) == 2  # its eval_episodes
    assert list(rows["q_initial"]) == list(own["q_initial"]) and list(rows["return"]) == list(own["return"])


def test_evaluate_passes_over_exactly_the_evaluations_a_run_made(tmp_path, monkeypatch):
    """400 steps of 2, evaluated every 300: at 0, 300 and 400, so the final one is the third."""
    root = tmp_path / "results"
    tiny = {"steps": 400, "eval_every": 300, "eval_episodes": 1, "episode_steps": 100, "init_steps": 100,
            "batch_size": 16, "hidden": 16, "record": False, "precision": "fp32", "action_repeat": 2}
    cfg = suite.load("smoke").config("ddpg", TASK, tiny)
    train_group(GroupSpec("smoke", "ddpg", TASK, [0], cfg, root), lambda p: None)
    own = pd.read_parquet(run_of(root / "smoke", "ddpg", 0) / "evals.parquet")
    assert sorted(own["step"].unique()) == [0, 300, 400] and scoring.evaluations_before(cfg, 400) == 2
    assert cli_main(monkeypatch, "export", str(root / "smoke"), str(tmp_path / "dest")) == 0
    assert cli_main(monkeypatch, "evaluate", str(tmp_path / "dest")) == 0
    rows = pd.read_parquet(tmp_path / "dest" / "evaluate.parquet")
    assert list(rows["return"]) == list(own.query("step == 400")["return"])


def test_record_plays_an_exported_policy_without_q(exported, tmp_path, monkeypatch):
    _, dest = exported
    path = tmp_path / "sac.rrd"
    assert cli_main(monkeypatch, "record", str(dest), "--agent", "sac", "--task", TASK, "--out", str(path)) == 0
    entities = {c.entity_path for c in RrdReader(path).stream().to_chunks()}
    assert {"/sac/action", "/sac/return", "/sac/reward"} <= entities
    assert "/sac/q" not in entities and "/sac/log_prob" not in entities  # no critic: nothing that reads it


def not_a_policy(path):
    path.write_bytes(b"\x00garbage" * 40)


def a_pickle(path):
    path.write_bytes(pickle.dumps({"actor": {}}))


def shapes_that_do_not_fit(path):
    with safe_open(path, "pt") as f:
        meta, tensors = f.metadata(), {k: f.get_tensor(k) for k in f.keys()}
    tensors = {k: torch.zeros(*v.shape[:-1], v.shape[-1] + 1) for k, v in tensors.items()}
    path.write_bytes(save(tensors, metadata={**meta, "sha256": policyfile.digest(tensors)}))


def edited_weights(path):
    with safe_open(path, "pt") as f:
        meta, tensors = f.metadata(), {k: f.get_tensor(k) for k in f.keys()}
    name = sorted(tensors)[0]
    tensors[name] = tensors[name] + 1e-3
    path.write_bytes(save(tensors, metadata=meta))


def another_seeds_file(path):
    other = path.parents[2] / "seed=1" / "policy" / path.name
    shutil.copyfile(other, path)


def no_metadata(path):
    with safe_open(path, "pt") as f:
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    path.write_bytes(save(tensors))


def a_fifo(path):
    path.unlink()
    os.mkfifo(path)


@pytest.mark.parametrize("damage, message", [
    (not_a_policy, "is not a policy file (not safetensors"),
    (a_fifo, "is a FIFO, not a plain file"),
    (a_pickle, "is not a policy file (not safetensors"),
    (shapes_that_do_not_fit, "does not fit"),
    (edited_weights, "do not match their digest"),
    (another_seeds_file, "its seed is '1', the run's is '0'"),
    (no_metadata, "is not a harness policy file"),
])
@pytest.mark.parametrize("command", ["evaluate", "record"])
def test_a_policy_file_that_is_not_this_runs_policy_is_one_line_and_exit_2(exported, tmp_path, monkeypatch, capsys,
                                                                         damage, message, command):
    folder = copy_of(exported, tmp_path)
    damage(store.policy_path(run_of(folder, "sac", 0), FINAL, ".safetensors"))
    if command == "evaluate":
        args = ["--agents", "sac", "--seeds", "0", "--out", str(tmp_path / "x.parquet")]
    else:
        args = ["--agent", "sac", "--task", TASK, "--out", str(tmp_path / "x.rrd")]
    assert cli_main(monkeypatch, command, str(folder), *args) == 2
    one_line_error(capsys, "step_400.safetensors", message)


def test_evaluate_a_folder_without_configs_or_runs_is_one_line_and_exit_2(exported, tmp_path, monkeypatch, capsys):
    folder = copy_of(exported, tmp_path)
    for config in folder.rglob("config.json"):
        config.unlink()
    assert cli_main(monkeypatch, "evaluate", str(folder)) == 2
    one_line_error(capsys, "no config.json to check it against")
    assert cli_main(monkeypatch, "evaluate", str(tmp_path / "empty")) == 2
    one_line_error(capsys, "no runs under")
    assert not (folder / "evaluate.parquet").exists()


@pytest.mark.parametrize("args, message", [
    (["--agents", "sacc"], "unknown agent 'sacc'; did you mean sac"),
    (["--seeds", "7"], "unknown seed '7'"),
    (["--seeds", "x"], "--seeds must be comma-separated integers"),
    (["--episodes", "0"], "--episodes must be positive"),
    (["--out", "evals.csv"], "--out must name a .parquet file"),
])
def test_evaluate_bad_options_are_one_line_and_exit_2(exported, monkeypatch, capsys, args, message):
    assert cli_main(monkeypatch, "evaluate", str(exported[1]), *args) == 2
    one_line_error(capsys, message)
