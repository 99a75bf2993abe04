"""The command line end to end, in real processes, on a tiny slice of the smoke suite."""

import json
import shutil
import subprocess

import pandas as pd
import pytest

from conftest import harness_cmd
from harness import runstate, store

TINY = ["--suite", "smoke", "--agents", "sac,td3", "--tasks", "cartpole-swingup", "--steps", "400",
        "--set", "eval_every=200", "--set", "init_steps=100", "--set", "episode_steps=100", "--workers", "2"]


def harness(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(harness_cmd(*args), capture_output=True, text=True, cwd=cwd, timeout=600)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("results")
    result = harness("run", *TINY, "--out", str(out))
    assert result.returncode == 0, result.stdout + result.stderr
    return out, result


def test_run_writes_every_file_of_the_layout(tiny_run):
    out, result = tiny_run
    assert "eval at 400" in result.stdout
    for agent in ("sac", "td3"):
        for seed in (0, 1):
            run = store.run_dir(out, "smoke", agent, "cartpole-swingup", seed)
            evals = pd.read_parquet(run / "evals.parquet")
            assert evals["step"].dtype == "int64" and evals["return"].dtype == "float64"
            assert sorted(evals["step"].unique()) == [0, 200, 400]
            assert len(evals) == 3 * 2  # 3 evaluations of eval_episodes=2
            train = pd.read_parquet(run / "train.parquet")
            assert list(train["step"]) == [100, 200, 300, 400]
            assert train["critic_loss"].notna().sum() == 3  # no updates before init_steps
            cfg = json.loads((run / "config.json").read_text())
            assert cfg["config"]["steps"] == 400 and cfg["seed"] == seed and len(cfg["config_hash"]) == 16
            assert cfg["versions"]["torch"] and cfg["protocol"]["eval_episodes"] == 2
            assert json.loads((run / "status.json").read_text())["state"] == "done"
            assert (run / "policy" / "step_400.pt").exists()
            assert (run / "rollouts" / "step_400.rrd").stat().st_size > 10_000
        assert store.log_path(out, "smoke", agent, "cartpole-swingup").read_text().count("eval at") == 3
    assert not list((out / "smoke" / "checkpoints").iterdir())
    assert len(store.load(out / "smoke")) == 2 * 2 * 6


def test_rerun_skips_done_runs(tiny_run):
    out, _ = tiny_run
    result = harness("run", *TINY, "--out", str(out))
    assert result.returncode == 0
    assert "0 run groups to train, 4 runs skipped" in " ".join(result.stdout.split())
    assert result.stdout.count(": done") == 4


def test_changed_config_is_refused_with_the_difference(tiny_run):
    out, _ = tiny_run
    result = harness("run", *TINY, "--set", "lr=0.001", "--out", str(out))
    assert result.returncode == 2
    assert "lr: 0.0003 -> 0.001" in result.stderr and "--force" in result.stderr
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_status_lists_every_run(tiny_run):
    out, _ = tiny_run
    result = harness("status", str(out / "smoke"))
    assert result.returncode == 0 and "4 done" in result.stdout


def test_export_copies_done_runs_results_only(tiny_run, tmp_path):
    out, _ = tiny_run
    suite_dir = tmp_path / "smoke"
    shutil.copytree(out / "smoke", suite_dir)
    unfinished = store.run_dir(tmp_path, "smoke", "sac", "cartpole-swingup", 1)
    runstate.write(unfinished, "pending", 200)
    dest = tmp_path / "committed"

    result = harness("export", str(suite_dir), str(dest))
    assert result.returncode == 0, result.stderr
    assert "copied 3 done runs" in result.stdout and "left out 1 not done" in result.stdout
    copied = sorted(p.relative_to(dest) for p in dest.rglob("*") if p.is_file())
    files = set(store.RESULT_FILES + store.LATER_FILES)
    assert len(copied) == 3 * len(files) and {p.name for p in copied} == files
    assert not (dest / unfinished.relative_to(suite_dir)).exists()
    run = store.run_dir(tmp_path, "smoke", "td3", "cartpole-swingup", 0)
    pd.testing.assert_frame_equal(pd.read_parquet(dest / run.relative_to(suite_dir) / "evals.parquet"),
                                  pd.read_parquet(run / "evals.parquet"))
    assert harness("export", str(tmp_path / "nothing"), str(dest)).returncode == 2


def test_dry_run_writes_nothing(tmp_path):
    result = harness("run", "--suite", "dmc5", "--seeds", "5", "--dry-run", "--out", str(tmp_path))
    assert result.returncode == 0
    assert "20 run groups to train" in " ".join(result.stdout.split())
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("args, message", [
    (["run", "--suite", "nope"], "unknown suite 'nope'"),
    (["run", "--suite", "smoke", "--agents", "sacc"], "did you mean sac"),
    (["run", "--suite", "smoke", "--tasks", "walker-rn"], "did you mean walker-run"),
    (["run", "--suite", "smoke", "--set", "lrr=1"], "did you mean lr"),
    (["run", "--suite", "smoke", "--set", "steps"], "--set takes key=value"),
    (["run", "--suite", "smoke", "--steps", "0"], "steps must be in [1, 100,000,000], got 0"),
    (["run", "--suite", "smoke", "--seeds", "-1"], "--seeds must be in 1..1000"),
    (["run", "--suite", "smoke", "--seed-list", "0,x"], "comma-separated integers"),
    (["run", "--suite", "smoke", "--set", "batch_size=1.5"], "batch_size must be int"),
    (["run", "--suite", "smoke", "--device", "tpu"], "--device must be cpu or cuda"),
    (["status", "/nonexistent/dir"], "no runs under"),
])
def test_user_mistakes_are_one_line_and_exit_2(tmp_path, args, message):
    result = harness(*args, "--out", str(tmp_path)) if args[0] == "run" else harness(*args)
    assert result.returncode == 2, result.stderr
    assert message in result.stderr
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not any(tmp_path.iterdir())


def test_unwritable_results_folder(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    result = harness("run", *TINY, "--out", str(blocker))
    assert result.returncode == 2 and "cannot write results" in result.stderr


def test_force_replaces_runs_with_the_new_configuration(tiny_run):
    # Last in this file: it changes the shared tiny run.
    out, _ = tiny_run
    result = harness("run", *TINY, "--set", "lr=0.001", "--force", "--out", str(out))
    assert result.returncode == 0, result.stdout + result.stderr
    for seed in (0, 1):
        run = store.run_dir(out, "smoke", "sac", "cartpole-swingup", seed)
        assert json.loads((run / "config.json").read_text())["config"]["lr"] == 0.001
        assert json.loads((run / "status.json").read_text())["state"] == "done"
        assert sorted(pd.read_parquet(run / "evals.parquet")["step"].unique()) == [0, 200, 400]
        assert not (run / "lock.json").exists()
