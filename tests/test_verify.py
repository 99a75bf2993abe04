"""`harness verify`: a committed run re-trained at its own commit is identical, and damage is caught."""

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from conftest import cli_main, harness_cmd
from harness import store, verify
from harness.config import config_hash

TASK = "cartpole-swingup"
# sac seeds 0 and 1 in one group: evaluations at 0, 100 and 200 (2 episodes each), updates from step 50.
TINY = ["--suite", "smoke", "--agents", "sac", "--tasks", TASK, "--seed-list", "0,1", "--steps", "200",
        "--set", "eval_every=100", "--set", "init_steps=50", "--set", "episode_steps=50", "--set", "hidden=16",
        "--set", "batch_size=16", "--set", "record=false", "--workers", "1"]


def head() -> str:
    return verify.git(verify.repository(), "rev-parse", "HEAD").stdout.strip()


@pytest.fixture(scope="module")
def committed(tmp_path_factory) -> Path:
    """TINY trained by HEAD's own tree (not the working tree, which may hold uncommitted changes),
    as a committed results folder: its configs name HEAD, as a checkout of it would have written."""
    tmp = tmp_path_factory.mktemp("verify")
    tree = verify.extract(verify.repository(), head(), tmp / "tree")
    done = subprocess.run([sys.executable, "-c", "from harness.cli import main; main()", "run", *TINY,
                           "--out", str(tmp / "results")], cwd=tree, env={**os.environ, "PYTHONPATH": str(tree)},
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    folder = tmp / "results" / "smoke"
    for seed in (0, 1):
        edit(folder, seed, lambda meta: meta | {"git_commit": head(),
                                                "starts": [s | {"git_commit": head()} for s in meta["starts"]]})
    return folder


def run_path(folder: Path, seed: int) -> Path:
    return store.run_in(folder, "sac", TASK, seed)


def edit(folder: Path, seed: int, change) -> None:
    path = run_path(folder, seed) / "config.json"
    store.write_json(path, change(json.loads(path.read_text())))


def nudge(folder: Path, seed: int, step: int, episode: int) -> float:
    """Move one evaluation return of the committed run by one unit in the last place; the old value."""
    path = run_path(folder, seed) / "evals.parquet"
    frame = pd.read_parquet(path)
    row = frame.index[(frame["step"] == step) & (frame["episode"] == episode)][0]
    old = frame.loc[row, "return"]
    frame.loc[row, "return"] = np.nextafter(old, np.inf)
    store.write_rows(path, frame.to_dict("records"), store.EVAL_SCHEMA)
    return float(old)


def run_verify(monkeypatch, tmp_path, folder: Path, *args: str) -> tuple[int, dict[str, dict]]:
    """`harness verify FOLDER ARGS` with its temporary folders under tmp_path/tmp, which it must
    leave empty; the exit code and each run's outcome."""
    scratch = tmp_path / "tmp"
    scratch.mkdir(exist_ok=True)
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    out = tmp_path / "outcomes.json"
    code = cli_main(monkeypatch, "verify", str(folder), "--out", str(out), *args)
    assert not list(scratch.iterdir())
    return code, {o["run"]: o for o in json.loads(out.read_text())["runs"]}


def copy(committed: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(committed, tmp_path / "smoke"))


def test_an_untampered_run_is_identical_and_one_ulp_in_its_parquet_fails(committed, tmp_path, monkeypatch, capsys):
    folder = copy(committed, tmp_path)
    tree = verify.extract(verify.repository(), head(), tmp_path / "tree")
    edit(folder, 0, lambda meta: meta | {"agent_source_sha256": verify.agents_sha256(tree)})
    old = nudge(folder, 1, 200, 1)
    code, outcomes = run_verify(monkeypatch, tmp_path, folder)
    assert code == 1
    assert "training sac on cartpole-swingup, seeds 0,1, to step 200" in capsys.readouterr().out
    same, tampered = outcomes[f"sac/{TASK}/0"], outcomes[f"sac/{TASK}/1"]
    assert same["result"] == "identical" and same["rows"] == 6 and same["rows_differing"] == 0
    assert same["machine"] == "same" and same["commit"] == head() and same["train_first_step"] is None
    assert tampered["result"] == "FAIL" and tampered["rows_differing"] == 1
    assert (tampered["step"], tampered["episode"], tampered["column"]) == (200, 1, "return")
    assert tampered["retrained"] == old and tampered["abs_diff"] == abs(np.nextafter(old, np.inf) - old) > 0


@pytest.mark.slow
def test_a_seed_trained_alone_verifies_a_seed_trained_in_a_pair(committed, tmp_path, monkeypatch):
    """At HEAD a seed's numbers do not depend on its group, so --runs trains only the seed named."""
    folder = copy(committed, tmp_path)
    code, outcomes = run_verify(monkeypatch, tmp_path, folder, "--runs", f"sac/{TASK}/1", "--steps", "150")
    assert code == 0 and list(outcomes) == [f"sac/{TASK}/1"]
    outcome = outcomes[f"sac/{TASK}/1"]
    assert outcome["trained"] == "1" and outcome["steps"] == 100 and outcome["rows"] == 4  # rounded to an evaluation
    assert outcome["result"] == "identical"


def test_a_changed_hyperparameter_fails_with_or_without_its_hash(committed, tmp_path, monkeypatch):
    folder = copy(committed, tmp_path)

    def lr(meta: dict, rehash: bool) -> dict:
        cfg = meta["config"] | {"lr": meta["config"]["lr"] * 10}
        return meta | {"config": cfg, "config_hash": config_hash(cfg) if rehash else meta["config_hash"]}

    edit(folder, 0, lambda meta: lr(meta, rehash=False))
    edit(folder, 1, lambda meta: lr(meta, rehash=True))
    code, outcomes = run_verify(monkeypatch, tmp_path, folder)
    assert code == 1
    unhashed, rehashed = outcomes[f"sac/{TASK}/0"], outcomes[f"sac/{TASK}/1"]
    assert unhashed["result"] == "FAIL" and "does not hash to its config_hash" in unhashed["reason"]
    assert unhashed["rows"] is None  # refused before training
    # Trained with the changed lr, which acts from the first update on: the evaluation at 100 differs.
    assert rehashed["result"] == "FAIL" and rehashed["trained"] == "1"
    assert rehashed["step"] == 100 and rehashed["abs_diff"] > 0 and rehashed["train_first_step"] == 100


def test_an_agent_source_other_than_the_commits_fails_before_training(committed, tmp_path, monkeypatch, capsys):
    folder = copy(committed, tmp_path)
    for seed in (0, 1):
        edit(folder, seed, lambda meta: meta | {"agent_source_sha256": "0" * 64})
    code, outcomes = run_verify(monkeypatch, tmp_path, folder)
    assert code == 1 and "training" not in capsys.readouterr().out
    for outcome in outcomes.values():
        assert outcome["result"] == "FAIL" and "agents/ at" in outcome["reason"] and "records 000000000000" in outcome["reason"]


def prepared(folder: Path, seed: int, steps: int = 200) -> verify.Run:
    return verify.prepare(verify.repository(), folder, [f"sac/{TASK}/{seed}"], steps)[0]


def test_a_difference_on_another_machine_is_reported_not_failed(committed, tmp_path):
    """`check` against a twin that is the committed run itself, as it was before the change."""
    folder = copy(committed, tmp_path)
    out = tmp_path / "retrained"
    shutil.copytree(run_path(committed, 0), store.run_in(out / "verify", "sac", TASK, 0))
    run = prepared(folder, 0)
    [job] = verify.plan(verify.repository(), [run])
    assert verify.check(run, job, out, None).result == "identical"
    nudge(folder, 0, 100, 0)
    assert verify.check(prepared(folder, 0), job, out, None).result == "FAIL"
    edit(folder, 0, lambda meta: meta | {"starts": [s | {"machine": s["machine"] | {"cpu": "Other CPU"}}
                                                    for s in meta["starts"]]})
    elsewhere = verify.check(prepared(folder, 0), job, out, None)
    assert elsewhere.result == "differs (other machine)" and elsewhere.machine.startswith("CPU Other CPU (here ")
    assert (elsewhere.step, elsewhere.episode) == (100, 0)
    # A missing row is no rounding: it fails on any machine.
    path = run_path(folder, 0) / "evals.parquet"
    store.write_rows(path, pd.read_parquet(path).iloc[1:].to_dict("records"), store.EVAL_SCHEMA)
    gone = verify.check(prepared(folder, 0), job, out, None)
    assert gone.result == "FAIL" and gone.reason == "the committed file has no row at step 0, episode 0"
    path.write_bytes(b"not parquet")
    broken = verify.check(prepared(folder, 0), job, out, None)
    assert broken.result == "FAIL" and broken.reason.startswith(f"{path}: unreadable")


def test_the_machine_differs_by_cpu_threads_versions_or_a_first_start_not_recorded():
    here = store.machine()
    start = {"step": 0, "machine": here, "torch_threads": 1}
    meta = {"device": "cpu", "starts": [start], "versions": store.versions()}
    assert verify.machine_difference(meta, 100) is None
    assert verify.machine_difference(meta | {"starts": [start, start | {"step": 100, "torch_threads": 4}]}, 100) is None
    assert verify.machine_difference(meta | {"starts": [start | {"torch_threads": 4}]}, 100) == "4 torch threads (here 1)"
    assert "CPU Intel (here" in verify.machine_difference(meta | {"starts": [start | {"machine": {"cpu": "Intel"}}]}, 100)
    assert verify.machine_difference(meta | {"versions": {"torch": "0.1"}}, 100) == f"torch 0.1 (here {store.versions()['torch']})"
    assert verify.machine_difference(meta | {"starts": [start | {"step": 48}]}, 100) == "the machine of its first steps is not recorded"
    assert verify.machine_difference(meta | {"device": "cuda"}, 100) == "trained on cuda, whose model is not recorded"


def fake_run(path: Path, commit: str, seed: int, group: list[int], lr: float = 3e-4) -> verify.Run:
    meta = {"agent": "sac", "task": TASK, "seed": seed, "group_seeds": group, "config": {"steps": 200, "lr": lr}}
    return verify.Run(path, "sac", TASK, seed, meta, commit, 200)


def test_runs_of_commits_before_group_independence_retrain_their_whole_group(tmp_path):
    repo = verify.repository()
    before = verify.git(repo, "rev-parse", "3825599").stdout.strip()  # dmc5-100k's commit
    assert verify.group_independent(repo, head()) and verify.group_independent(repo, verify.GROUP_INDEPENDENT_SINCE)
    assert not verify.group_independent(repo, before)
    [job] = verify.plan(repo, [fake_run(tmp_path, before, 1, [0, 1, 2])])
    assert job.seeds == [0, 1, 2]
    [job] = verify.plan(repo, [fake_run(tmp_path, head(), 1, [0, 1, 2]), fake_run(tmp_path, head(), 2, [0, 1, 2])])
    assert job.seeds == [1, 2] and len(job.runs) == 2
    jobs = verify.plan(repo, [fake_run(tmp_path, before, 1, [0, 1]), fake_run(tmp_path, before, 0, [0, 1], lr=1e-3)])
    assert [j.seeds for j in jobs] == [[0, 1], [0, 1]]  # a seed whose config differs trains its group on its own


def test_train_runs_the_commits_own_tree_with_every_recorded_key(tmp_path):
    """A stand-in tree whose `harness run` records how it was called: its own code, not the installed."""
    tree = tmp_path / "tree"
    (tree / "harness").mkdir(parents=True)
    (tree / "harness" / "__init__.py").write_text("")
    (tree / "harness" / "cli.py").write_text(
        "import json, sys\nfrom pathlib import Path\nimport harness\n"
        "def main():\n"
        "    out = Path(sys.argv[sys.argv.index('--out') + 1])\n"
        "    (out / 'called.json').write_text(json.dumps({'file': harness.__file__, 'argv': sys.argv[1:]}))\n")
    job = verify.Job(head(), "sac-fixed", TASK, {"steps": 200, "lr": 1e-05, "precision": "fp32", "record": False},
                     "cpu", [3, 4])
    assert verify.train(tree, job, tmp_path / "out") is None
    called = json.loads((tmp_path / "out" / "called.json").read_text())
    assert called["file"] == str(tree / "harness" / "__init__.py")
    argv = called["argv"]
    assert argv[:2] == ["run", "--suite"] and argv[argv.index("--seed-list") + 1] == "3,4"
    assert argv[argv.index("--steps") + 1] == "200" and argv[argv.index("--agents") + 1] == "sac-fixed"
    assert [argv[i + 1] for i, a in enumerate(argv) if a == "--set"] == ["lr=1e-05", 'precision="fp32"', "record=false"]
    (tree / "harness" / "cli.py").write_text("import sys\ndef main():\n    print('harness: error: no such option')\n"
                                             "    sys.exit(2)\n")
    assert verify.train(tree, job, tmp_path / "out2").endswith("exited 2: harness: error: no such option")


def one_line_error(capsys, *expected: str) -> None:
    err = capsys.readouterr().err
    assert all(text in err for text in expected), err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("damage, args, message", [
    ("configs", [], "has a config.json"),
    ("foreign", [], "is not in this repository"),
    ("dirty", [], "never committed"),
    (None, ["--steps", "0"], "--steps must be positive, got 0"),
    (None, ["--steps", "-5"], "--steps must be positive, got -5"),
    (None, ["--steps", "50"], "reaches no evaluation"),
    (None, ["--runs", "td3/*/*"], "names no run"),
    (None, ["--out", "x.txt"], "--out must name a .csv or .json file"),
])
def test_bad_input_is_one_line_and_exit_2(committed, tmp_path, monkeypatch, capsys, damage, args, message):
    folder = copy(committed, tmp_path)
    for seed in (0, 1):
        if damage == "configs":
            (run_path(folder, seed) / "config.json").unlink()
        elif damage == "foreign":
            edit(folder, seed, lambda meta: meta | {"starts": [], "git_commit": "0123456789abcdef" * 2 + "01234567"})
        elif damage == "dirty":
            edit(folder, seed, lambda meta: meta | {"starts": [], "git_commit": head() + "+dirty"})
    assert cli_main(monkeypatch, "verify", str(folder), *args) == 2
    one_line_error(capsys, message)


def test_a_folder_without_runs_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys):
    assert cli_main(monkeypatch, "verify", str(tmp_path)) == 2
    one_line_error(capsys, "no runs under")


def processes() -> list[tuple[int, int, int]]:
    """(pid, parent pid, process group) of every live process."""
    found = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            stat = (proc / "stat").read_text()
        except OSError:
            continue
        state, ppid, pgrp = stat[stat.rindex(")") + 2:].split()[:3]
        if state != "Z":
            found.append((int(proc.name), int(ppid), int(pgrp)))
    return found


def test_ctrl_c_kills_the_training_and_removes_its_temporary_folders(committed, tmp_path):
    # Started as a shell starts a background job, SIGINT ignored: verify takes it all the same, as in a
    # terminal's foreground (the same handler), and as `harness run` does.
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    verifying = subprocess.Popen(harness_cmd("verify", str(committed)), env={**os.environ, "TMPDIR": str(scratch)},
                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                 preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    deadline, group = time.monotonic() + 120, []
    while len(group) < 2:  # the training's process group: its `harness run` and that one's worker
        assert time.monotonic() < deadline and verifying.poll() is None
        time.sleep(0.2)
        children = [pid for pid, ppid, _ in processes() if ppid == verifying.pid]
        group = [pid for pid, _, pgrp in processes() if children and pgrp == children[0]]
    verifying.send_signal(signal.SIGINT)
    assert verifying.wait(timeout=60) == 130
    assert "Traceback" not in verifying.stderr.read()
    assert not list(scratch.iterdir())
    assert not [pid for pid, _, pgrp in processes() if pgrp == children[0]]
