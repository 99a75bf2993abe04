"""Hostile and broken inputs: a results folder cannot reach outside itself, values that cannot be
right are refused before anything trains, and broken files are named in one line, never a
traceback. Grouped by class, as the red-team pass that found them."""

import errno
import hashlib
import json
import multiprocessing as mp
import os
import re
import resource
import shutil
import signal
import socket
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch

from conftest import POISONED, ROOT, STUCK, cli_main, ctrl_c_when_stuck, harness_cmd
from harness import checkpoint, lock, runstate, store, suite, untrusted, workdir
from harness.groupstate import CHECKPOINT_FORMAT
from harness.loop import GroupSpec, train_group

TASK = "cartpole-swingup"
TINY = {"steps": 400, "eval_every": 200, "eval_episodes": 1, "episode_steps": 100, "init_steps": 100,
        "batch_size": 16, "hidden": 16, "record": False, "precision": "fp32"}


def one_line_error(capsys, *expected: str) -> str:
    err = capsys.readouterr().err
    assert err.startswith("harness: error:") and err.count("\n") == 1, err
    assert "Traceback" not in err
    for text in expected:
        assert text in err, err
    return err


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One done sac run (seed 0) of the smoke suite with tiny settings: a results folder to break."""
    root = tmp_path_factory.mktemp("results")
    cfg = suite.load("smoke").config("sac", TASK, TINY)
    train_group(GroupSpec("smoke", "sac", TASK, [0], cfg, root), lambda p: None)
    return root


def copy_of(trained, tmp_path):
    shutil.copytree(trained, tmp_path / "results")
    return tmp_path / "results"


def outside(tmp_path):
    """A folder outside every results folder, with a file that must survive."""
    target = tmp_path / "outside"
    target.mkdir()
    (target / "precious.txt").write_text("keep me")
    return target


RUN = ["run", "--suite", "smoke", "--agents", "sac", "--tasks", TASK, "--seeds", "1",
       *[x for k, v in TINY.items() if k != "steps" for x in ("--set", f"{k}={str(v).lower()}")], "--steps", "400"]


# -- 1. a results folder cannot reach outside itself --------------------------------------------

@pytest.mark.parametrize("force", [False, True])
def test_a_run_folder_linked_outside_is_refused_and_nothing_outside_changes(trained, tmp_path, monkeypatch,
                                                                          capsys, force):
    root, target = copy_of(trained, tmp_path), outside(tmp_path)
    run = store.run_dir(root, "smoke", "sac", TASK, 0)
    shutil.rmtree(run)
    run.symlink_to(target, target_is_directory=True)
    assert cli_main(monkeypatch, *RUN, "--out", str(root), *(["--force"] if force else [])) == 2
    one_line_error(capsys, "is a symlink to", "outside")
    assert sorted(p.name for p in target.iterdir()) == ["precious.txt"]


@pytest.mark.parametrize("name", ["config.json", "evals.parquet", "train.parquet", "status.json"])
def test_export_never_copies_a_linked_file(trained, tmp_path, monkeypatch, capsys, name):
    root, target = copy_of(trained, tmp_path), outside(tmp_path)
    run = store.run_dir(root, "smoke", "sac", TASK, 0)
    (run / name).unlink()
    (run / name).symlink_to(target / "precious.txt")
    dest = tmp_path / "export"
    assert cli_main(monkeypatch, "export", str(root / "smoke"), str(dest)) == 2
    one_line_error(capsys, name, "outside")
    assert not dest.exists()


@pytest.mark.parametrize("link", ["logs", "rollouts", "policy", "checkpoints"])
def test_linked_logs_rollouts_policies_or_checkpoints_are_refused(trained, tmp_path, monkeypatch, capsys, link):
    root, target = copy_of(trained, tmp_path), outside(tmp_path)
    run = store.run_dir(root, "smoke", "sac", TASK, 0)
    where = {"logs": root / "smoke" / "logs", "checkpoints": root / "smoke" / "checkpoints"}.get(link, run / link)
    shutil.rmtree(where, ignore_errors=True)
    where.symlink_to(target, target_is_directory=True)
    for args in (RUN + ["--out", str(root), "--force"], ["status", str(root / "smoke")],
                 ["report", str(root / "smoke"), "--out", str(tmp_path / "r")]):
        assert cli_main(monkeypatch, *args) == 2
        one_line_error(capsys, "outside")
    assert sorted(p.name for p in target.iterdir()) == ["precious.txt"]


def test_a_log_hard_linked_to_a_file_outside_is_refused_and_the_file_is_not_written(trained, tmp_path, monkeypatch,
                                                                                    capsys):
    root, target = copy_of(trained, tmp_path), outside(tmp_path)
    logs = root / "smoke" / "logs"
    logs.mkdir(exist_ok=True)
    log = store.log_path(root, "smoke", "sac", TASK)
    log.unlink(missing_ok=True)
    log.hardlink_to(target / "precious.txt")
    assert cli_main(monkeypatch, *RUN, "--out", str(root), "--force") == 2
    one_line_error(capsys, "is a hard link", "a copy of its own")
    assert (target / "precious.txt").read_text() == "keep me"


def test_a_link_that_stays_inside_the_folder_is_fine(trained, tmp_path, monkeypatch, capsys):
    root = copy_of(trained, tmp_path)
    run = store.run_dir(root, "smoke", "sac", TASK, 0)
    (run / "notes").symlink_to(run / "config.json")
    assert cli_main(monkeypatch, "status", str(root / "smoke")) == 0


def test_a_suite_file_cannot_name_a_folder_above_out(tmp_path, monkeypatch, capsys):
    path = tmp_path / "...toml"  # its stem is '..'
    path.write_text('agents = ["sac"]\ntasks = ["cartpole-swingup"]\n')
    assert cli_main(monkeypatch, "run", "--suite", str(path), "--out", str(tmp_path / "out"), "--dry-run") == 2
    one_line_error(capsys, "file name is its results folder's name")
    assert not (tmp_path / "out").exists()


# -- 2. values that cannot be right are refused before anything trains --------------------------

@pytest.mark.parametrize("args, message", [
    (["--set", "gamma=2"], "gamma must be in [0, 1), got 2.0"),
    (["--set", "log_std_min=3.0"], "log_std_min (3) must be below log_std_max (2)"),
    (["--set", "alpha=nan"], "alpha must be in (0, 10000], got nan"),
    (["--set", "lr=inf"], "lr must be in (0, 1], got inf"),
    (["--set", "tau=-1"], "tau must be in (0, 1], got -1.0"),
    (["--steps", "100000000000"], "steps must be in [1, 100,000,000]"),
    (["--seeds", "100000000"], "--seeds must be in 1..1000"),
    (["--seed-list", "4294967296"], "distinct integers in 0..4294967295"),
    (["--agents", ""], "--agents names no agent"),
    (["--tasks", ","], "--tasks names no task"),
    (["--agents", "sac,sac"], "--agents names sac more than once"),
    (["--tasks", "cartpole-swingup,cartpole-swingup"], "--tasks names cartpole-swingup more than once"),
])
def test_impossible_values_exit_2_and_write_nothing(tmp_path, monkeypatch, capsys, args, message):
    assert cli_main(monkeypatch, "run", "--suite", "smoke", "--out", str(tmp_path / "out"), *args) == 2
    one_line_error(capsys, message)
    assert not (tmp_path / "out").exists()


def test_an_empty_out_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert cli_main(monkeypatch, "run", "--suite", "smoke", "--out", "") == 2
    one_line_error(capsys, "--out is empty")
    assert not any(tmp_path.iterdir())


# -- 3. broken files are named in one line, and the command goes on where it can ----------------

def two_seeds(trained, tmp_path) -> tuple[Path, Path]:
    """A copy of `trained` with seed 0 copied as a seed 1, so that a report has a run left when seed 0's
    is left out; returns the copy's root and seed 0's evals.parquet, to break."""
    root = copy_of(trained, tmp_path)
    second = store.run_dir(root, "smoke", "sac", TASK, 1)
    shutil.copytree(store.run_dir(root, "smoke", "sac", TASK, 0), second)
    evals = pd.read_parquet(second / "evals.parquet").assign(seed=1)
    store.write_rows(second / "evals.parquet", evals.to_dict("records"), store.EVAL_SCHEMA)
    return root, store.run_dir(root, "smoke", "sac", TASK, 0) / "evals.parquet"


def test_a_truncated_parquet_is_left_out_of_the_report_with_a_warning(trained, tmp_path):
    root, path = two_seeds(trained, tmp_path)
    path.write_bytes(path.read_bytes()[:100])
    with pytest.warns(UserWarning, match="evals.parquet: unreadable parquet"):
        rows = store.load(root / "smoke", "evals")
    assert set(rows["seed"]) == {1}


@pytest.mark.parametrize("kind, column, bad, said", [
    ("evals", "return", float("inf"), "1 return not a finite number"),
    ("evals", "return", float("nan"), "1 return not a finite number"),
    ("evals", "q_initial", float("-inf"), "infinite values in q_initial"),
    ("train", "alpha", 0.0, "1 temperature not above 0"),
])
def test_a_parquet_with_values_no_run_writes_is_left_out_with_a_warning(trained, tmp_path, kind, column, bad, said):
    root = copy_of(trained, tmp_path)
    second = store.run_dir(root, "smoke", "sac", TASK, 1)
    shutil.copytree(store.run_dir(root, "smoke", "sac", TASK, 0), second)
    evals = pd.read_parquet(second / "evals.parquet").assign(seed=1)
    store.write_rows(second / "evals.parquet", evals.to_dict("records"), store.EVAL_SCHEMA)
    train = pd.read_parquet(second / "train.parquet").assign(seed=1)
    store.write_rows(second / "train.parquet", train.to_dict("records"), store.TRAIN_SCHEMA)
    path = store.run_dir(root, "smoke", "sac", TASK, 0) / f"{kind}.parquet"
    rows = pd.read_parquet(path)
    rows.loc[rows.index[-1], column] = bad
    store.write_rows(path, rows.to_dict("records"), store.SCHEMAS[kind])
    with pytest.warns(UserWarning, match=f"{kind}.parquet: {said}; left out"):
        kept = store.load(root / "smoke", kind)
    assert set(kept["seed"]) == {1}


@pytest.mark.parametrize("content, reason", [
    ('{"state": 3, "step": 0}', "state must be one of"),
    ('{"state": "done", "step": "many"}', "step must be a non-negative integer"),
    ('{"state": "done", "step": 1, "last_eval_return": "high"}', "last_eval_return must be a finite number"),
    ('[1, 2]', "no readable status.json"),
    ('{"state": "do', "no readable status.json"),
])
def test_a_malformed_status_reads_as_unknown_with_what_is_wrong(trained, tmp_path, monkeypatch, capsys, content,
                                                                 reason):
    root = copy_of(trained, tmp_path)
    run = store.run_dir(root, "smoke", "sac", TASK, 0)
    (run / "status.json").write_text(content)
    assert runstate.read(run) == {"state": "unknown", "step": 0, "reason": runstate.read(run)["reason"]}
    assert reason in runstate.read(run)["reason"]
    assert cli_main(monkeypatch, "status", str(root / "smoke")) == 0
    assert "unknown" in capsys.readouterr().out


@pytest.mark.parametrize("content", ['{"pid": "x", "host": 1}', "[]", '{"host": "h"}', "garbage"])
def test_a_malformed_lock_is_taken_over(tmp_path, content):
    run = tmp_path / "run"
    run.mkdir()
    (run / lock.NAME).write_text(content)
    assert lock.holder(run) is None
    assert lock.acquire(run) is None
    assert json.loads((run / lock.NAME).read_text())["pid"] == os.getpid()


@pytest.mark.parametrize("content, message", [
    ('{"agent": "sac"}', "no 'config'"),
    ('{"config": [1]}', "config must be dict"),
    ('{"config": {}, "seed": "zero"}', "seed must be int"),
    ('{"config": {}, "starts": [1]}', "starts must be a list of objects"),
    ("[]", "not a readable JSON object"),
])
def test_a_malformed_config_is_one_line_for_run_and_record(trained, tmp_path, monkeypatch, capsys, content, message):
    root = copy_of(trained, tmp_path)
    run = store.run_dir(root, "smoke", "sac", TASK, 0)
    (run / "config.json").write_text(content)
    assert cli_main(monkeypatch, *RUN, "--out", str(root)) == 2
    one_line_error(capsys, "config.json", message, "--force")
    assert cli_main(monkeypatch, "record", str(root / "smoke"), "--agent", "sac", "--task", TASK) == 2
    one_line_error(capsys, "config.json", message)
    assert cli_main(monkeypatch, "status", str(root / "smoke")) == 0
    with pytest.warns(UserWarning, match="shown without its configuration"):
        from harness.report.merge import read_runs
        assert list(read_runs(root / "smoke")["state"]) == ["done"]


def test_a_policy_that_does_not_fit_names_the_shapes_that_differ(trained, tmp_path, monkeypatch, capsys):
    root = copy_of(trained, tmp_path)
    run = store.run_dir(root, "smoke", "sac", TASK, 0)
    meta = json.loads((run / "config.json").read_text())
    meta["config"]["hidden"] = 64
    (run / "config.json").write_text(json.dumps(meta))
    assert cli_main(monkeypatch, "record", str(root / "smoke"), "--agent", "sac", "--task", TASK) == 2
    err = one_line_error(capsys, "does not fit", "Error(s) in loading state_dict for Actor: ")
    assert re.search(r"net\.0\.weight is \[1, 5, 16\] in the file and \[1, 5, 64\] for the config", err), err


def test_export_leaves_out_a_done_run_without_its_files_and_refuses_a_file(trained, tmp_path, monkeypatch, capsys):
    root = copy_of(trained, tmp_path)
    (store.run_dir(root, "smoke", "sac", TASK, 0) / "train.parquet").unlink()
    dest = tmp_path / "export"
    assert cli_main(monkeypatch, "export", str(root / "smoke"), str(dest)) == 0
    captured = capsys.readouterr()
    assert "harness: warning:" in captured.err and "has no train.parquet; left out" in captured.err
    assert "nothing copied: no run under" in " ".join(captured.out.split()) and not dest.exists()
    (tmp_path / "afile").write_text("x")
    assert cli_main(monkeypatch, "export", str(root / "smoke"), str(tmp_path / "afile")) == 2
    one_line_error(capsys, "is a file")


def test_a_checkpoint_with_a_valid_checksum_but_other_content_is_skipped(tmp_path):
    cfg = suite.load("smoke").config("sac", TASK, TINY)
    spec = GroupSpec("smoke", "sac", TASK, [0, 1], cfg, tmp_path)
    checkpoint.save(spec.checkpoint_path, {"config_hash": spec_hash(cfg), "format": CHECKPOINT_FORMAT, "step": 200}, {})
    events = []
    assert train_group(spec, lambda p: events.append(p.event))
    assert any(e and "does not hold this group's state" in e for e in events)
    for seed in (0, 1):
        assert runstate.read(spec.run_dir(seed))["state"] == "done"


def spec_hash(cfg: dict) -> str:
    from harness.config import config_hash
    return config_hash(cfg)


# -- 4. a full disk stops the groups cleanly, and the same command resumes ------------------------

def limit_file_size() -> None:
    """Writes past 64 KiB fail with EFBIG, as a full disk fails them with ENOSPC (the same class)."""
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (64 * 1024, 64 * 1024))


@pytest.mark.slow
def test_a_full_disk_stops_cleanly_in_one_line_and_the_run_resumes(tmp_path, monkeypatch):
    args = [*RUN[:-2], "--steps", "400", "--set", "hidden=256", "--out", str(tmp_path)]
    # A process of its own: the file-size limit must bind the harness and its workers, not pytest.
    full = subprocess.run(harness_cmd(*args), capture_output=True, text=True, timeout=300, preexec_fn=limit_file_size)
    assert full.returncode == 1, full.stdout + full.stderr
    assert "Traceback" not in full.stderr and "Traceback" not in full.stdout
    errors = [ln for ln in full.stderr.splitlines() if ln.startswith("harness: error:")]
    assert len(errors) == 1 and "File too large writing" in errors[0] and "run the same command to resume" in errors[0]
    run = store.run_dir(tmp_path, "smoke", "sac", TASK, 0)
    assert runstate.read(run)["state"] in ("interrupted", "pending")  # not failed: nothing is wrong with it
    assert cli_main(monkeypatch, *args) == 0
    assert runstate.read(run)["state"] == "done"


# -- 5. two processes never both take a stale lock ------------------------------------------------

def contend(run: str, rounds: int, barrier, wins) -> None:
    won = []
    for r in range(rounds):
        barrier.wait()
        if lock.acquire(run) is None:
            won.append(r)
        barrier.wait()
    wins.put(won)


def test_exactly_one_of_many_processes_takes_over_a_stale_lock(tmp_path):
    run, rounds, procs = tmp_path / "run", 300, 4
    run.mkdir()
    dead = subprocess.Popen(["true"])
    dead.wait()
    ctx = mp.get_context("fork")
    barrier, wins = ctx.Barrier(procs + 1), ctx.Queue()
    workers = [ctx.Process(target=contend, args=(str(run), rounds, barrier, wins)) for _ in range(procs)]
    for w in workers:
        w.start()
    for _ in range(rounds):
        (run / lock.NAME).write_text(json.dumps({"host": os.uname().nodename, "pid": dead.pid, "started": 0}))
        barrier.wait()  # all try at once
        barrier.wait()  # all have tried
    won = [r for _ in workers for r in wins.get(timeout=60)]
    for w in workers:
        w.join()
    assert sorted(won) == list(range(rounds))  # every round exactly one winner


# -- 6. a kill during a finished group's clean-up leaves nothing behind for long -----------------

def test_a_leftover_checkpoint_of_a_done_group_is_removed_by_the_next_run(trained, tmp_path, monkeypatch, capsys):
    root = copy_of(trained, tmp_path)
    torn = store.checkpoint_dir(root, "smoke", "sac", TASK, [0]).with_name("sac_cartpole-swingup_seeds=0.prev")
    torn.mkdir(parents=True)
    (torn / "state.pt").write_bytes(b"torn")
    assert cli_main(monkeypatch, *RUN, "--out", str(root)) == 0
    assert "left behind by a group whose runs are done" in capsys.readouterr().out
    assert not torn.exists()


# -- issue 40, cause 1: nothing read from a results folder chooses code to import ----------------

EXAMPLES = ROOT / "docs" / "examples"
# What a module named by a results folder would do: run code where it is imported.
PLANTED = '''import pathlib
pathlib.Path(__file__).with_name("planted-ran").write_text("ran")
print("Beautiful is better than ugly.")
'''


# An outside agent: SAC under a name of its own.
AGENT_MODULE = 'from agents import sac\n\n\nclass {cls}(sac.SAC):\n    """SAC by another name"""\n\n' \
               '    PARAMS = sac.PARAMS\n'


def as_an_older_run(run, **changes) -> None:
    """config.json as the harness wrote it before it kept what a report needs of an agent, changed."""
    meta = json.loads((run / "config.json").read_text())
    for key in ("soft_critic", "obs_dim", "act_dim"):
        meta.pop(key, None)
    (run / "config.json").write_text(json.dumps({**meta, **changes}))


def run_with(**options: str) -> list[str]:
    """RUN with some of its options given other values, e.g. agents="my_module:MyAgent"."""
    args = list(RUN)
    for key, value in options.items():
        args[args.index(f"--{key}") + 1] = value
    return args


@pytest.mark.parametrize("base", ["notes:Zen", "this:Zen"])
def test_report_and_record_import_no_module_a_config_names(trained, tmp_path, monkeypatch, capsys, base):
    root = copy_of(trained, tmp_path)
    run = store.run_dir(root, "smoke", "sac", TASK, 0)
    as_an_older_run(run, base_agent=base)
    (tmp_path / "notes.py").write_text(PLANTED)  # beside the results folder, in the working directory
    monkeypatch.chdir(tmp_path)
    monkeypatch.delitem(sys.modules, "this", raising=False)  # `import this` prints the Zen only once
    assert cli_main(monkeypatch, "report", str(root / "smoke"), "--out", str(tmp_path / "r"), "--reps", "20") == 0
    captured = capsys.readouterr()
    assert "Beautiful is better" not in captured.out + captured.err
    assert not (tmp_path / "planted-ran").exists() and "this" not in sys.modules
    assert "does not say whether its critic is soft" in captured.err
    assert cli_main(monkeypatch, "record", str(root / "smoke"), "--agent", "sac", "--task", TASK) == 2
    one_line_error(capsys, f"run of agent {base!r}", "not built in", f"--agent-code {base}")
    assert not (tmp_path / "planted-ran").exists() and "this" not in sys.modules


@pytest.mark.parametrize("command", ["report", "status", "export"])
def test_only_a_name_the_user_gives_finds_code_in_the_working_directory(trained, tmp_path, monkeypatch, capsys,
                                                                          command):
    root = copy_of(trained, tmp_path)
    monkeypatch.chdir(tmp_path)
    args = {"report": ["--out", str(tmp_path / "r"), "--reps", "20"], "export": [str(tmp_path / "e")]}
    assert cli_main(monkeypatch, command, str(root / "smoke"), *args.get(command, [])) == 0
    assert str(tmp_path) not in sys.path and workdir.searched()[1] == []


@pytest.mark.parametrize("module", ["notes", "this"])
def test_a_task_module_a_config_names_is_imported_by_no_command_but_as_the_user_names_it(trained, tmp_path,
                                                                                         monkeypatch, capsys, module):
    # Only config.json says the run is of `gym:<module>:Hopper-v5`; its folder still says cartpole-swingup.
    root = copy_of(trained, tmp_path)
    run = store.run_dir(root, "smoke", "sac", TASK, 0)
    meta = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps({**meta, "task": f"gym:{module}:Hopper-v5"}))
    (tmp_path / "notes.py").write_text(PLANTED)  # in the working directory
    monkeypatch.chdir(tmp_path)
    monkeypatch.delitem(sys.modules, "this", raising=False)  # `import this` prints the Zen only once

    def ran() -> bool:
        captured = capsys.readouterr()
        return "Beautiful is better" in captured.out + captured.err or (tmp_path / "planted-ran").exists() \
            or "this" in sys.modules

    refusal = f"names the module {module}, which the harness imports only for a task you name"
    assert cli_main(monkeypatch, "export", str(root / "smoke"), str(tmp_path / "e")) == 0
    assert refusal in " ".join(capsys.readouterr().err.split()) and not ran()
    assert cli_main(monkeypatch, "evaluate", str(root / "smoke"), "--episodes", "1") == 2
    one_line_error(capsys, refusal, f"--env-code {module}")
    assert not ran()
    assert cli_main(monkeypatch, "record", str(root / "smoke"), "--agent", "sac", "--task", TASK) == 2
    one_line_error(capsys, refusal)
    assert not ran()
    # Named by the user, the module is imported (and found in the working directory, as `run` finds it).
    assert cli_main(monkeypatch, "export", str(root / "smoke"), str(tmp_path / "e"), "--env-code", module) == 0
    assert ran()


# A module of the working directory that an installed package (pandas: pytz) or a spawned worker
# (multiprocessing) would import if it found it: it must never run.
OPTIONAL = '''import os, pathlib
pathlib.Path(__file__).with_name(f"{__name__}-ran-{os.getpid()}").write_text("ran")
raise ImportError("planted")
'''
NAMED = '''import os, pathlib
pathlib.Path(__file__).with_name(f"named-{os.getpid()}").write_text("")
''' + AGENT_MODULE.format(cls="Named")


def test_run_finds_only_the_modules_the_user_names_in_its_working_directory(tmp_path):
    """Started as the `harness` console script starts (its own folder first on sys.path, not the
    working directory), with two workers: the agent's module loads in the parent and the workers,
    the modules pandas and a spawned worker would try do not."""
    work, scripts = tmp_path / "work", tmp_path / "bin"
    work.mkdir(), scripts.mkdir()
    (scripts / "harness_main.py").write_text("from harness.cli import main\nif __name__ == '__main__':\n    main()\n")
    for planted in ("pytz", "multiprocessing"):
        (work / f"{planted}.py").write_text(OPTIONAL)
    (work / "named_agent.py").write_text(NAMED)
    args = [*run_with(agents="named_agent:Named", tasks=f"{TASK},reacher-easy"), "--workers", "2",
            "--out", str(tmp_path / "out")]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONSAFEPATH"}  # as a user's shell has it
    proc = subprocess.Popen([sys.executable, str(scripts / "harness_main.py"), *args], cwd=work, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    output, _ = proc.communicate(timeout=600)
    assert not [p.name for p in work.glob("*-ran-*")], output
    assert proc.returncode == 0, output
    loaded = {int(p.name.removeprefix("named-")) for p in work.glob("named-*")}
    assert proc.pid in loaded and len(loaded) >= 2, loaded  # the parent's planning, and a worker's training
    for task in (TASK, "reacher-easy"):
        assert runstate.state(store.run_dir(tmp_path / "out", "smoke", "named_agent.Named", task, 0)) == "done"


def test_a_report_reads_what_it_needs_of_an_agent_from_config_json(trained, tmp_path, monkeypatch, capsys):
    root = copy_of(trained, tmp_path)
    meta = store.read_config(store.run_dir(root, "smoke", "sac", TASK, 0))
    assert (meta["soft_critic"], meta["obs_dim"], meta["act_dim"]) == (True, 5, 1)
    from harness.report.merge import read_runs
    from harness.report.overestimation import soft_critics
    from harness.report.temperature import action_dims

    runs = read_runs(root / "smoke").assign(base_agent="notes:Zen")  # no code by that name is looked for
    assert soft_critics(runs) == {"sac"}
    assert action_dims(runs.assign(act_dim=7), [TASK]) == {TASK: 7}  # the task's env is not built for it
    with pytest.warns(UserWarning, match="no action size known for made_up-task"):
        assert action_dims(runs.assign(act_dim=None), [TASK, "made_up-task"]) == {TASK: 1, "made_up-task": None}


def test_record_imports_an_outside_agent_only_when_the_user_names_it(trained, tmp_path, monkeypatch, capsys):
    root = copy_of(trained, tmp_path)
    # The docs' example agent is SAC with one more key: sac's saved policy loads into it.
    as_an_older_run(store.run_dir(root, "smoke", "sac", TASK, 0), base_agent="my_sac:ScaledEntropySAC")
    shutil.copy(EXAMPLES / "my_sac.py", tmp_path)  # found in the working directory, once named
    (tmp_path / "other_agent.py").write_text(AGENT_MODULE.format(cls="Other"))
    monkeypatch.chdir(tmp_path)
    monkeypatch.delitem(sys.modules, "my_sac", raising=False)
    record = ["record", str(root / "smoke"), "--agent", "sac", "--task", TASK, "--out", str(tmp_path / "a.rrd")]
    assert cli_main(monkeypatch, *record) == 2
    one_line_error(capsys, "--agent-code my_sac:ScaledEntropySAC")
    assert "my_sac" not in sys.modules
    assert cli_main(monkeypatch, *record, "--agent-code", "other_agent:Other") == 2
    err = capsys.readouterr().err
    assert "harness: importing user code for agent other_agent:Other (--agent-code)\n" in err
    assert "harness: error:" in err and "allow it with --agent-code my_sac:ScaledEntropySAC" in err
    assert cli_main(monkeypatch, *record, "--agent-code", "my_sac:ScaledEntropySAC") == 0
    assert "importing user code for agent my_sac:ScaledEntropySAC" in capsys.readouterr().err
    assert (tmp_path / "a.rrd").stat().st_size > 0
    assert cli_main(monkeypatch, *record, "--agent-code", "sac") == 2
    one_line_error(capsys, "a built-in agent needs no --agent-code")


# -- issue 40, cause 7: what `run` accepts, every other command reads back ------------------------

@pytest.mark.parametrize("module, cls", [("_private", "Agent"), ("evilagents", "Агент")])
def test_an_agent_whose_name_cannot_name_a_run_folder_is_refused_at_planning(tmp_path, monkeypatch, capsys, module,
                                                                               cls):
    (tmp_path / f"{module}.py").write_text(AGENT_MODULE.format(cls=cls))
    monkeypatch.chdir(tmp_path)
    assert cli_main(monkeypatch, *run_with(agents=f"{module}:{cls}"), "--out", str(tmp_path / "out"), "--dry-run") == 2
    one_line_error(capsys, f"{module}.{cls}/{TASK}/seed=0 cannot name a run folder", "ASCII")
    assert not (tmp_path / "out").exists()


def test_every_task_and_agent_run_accepts_names_a_run_folder(tmp_path):
    from harness import registry
    from harness.dmc import tasks

    for agent in registry.names():
        for task in [*tasks(), "gym:HalfCheetah-v5", "gym:my_envs:Cliff-v0"]:
            assert store.run_id(store.run_dir(tmp_path, "s", agent, task, 3)) == (agent, task, 3)


def test_a_run_of_a_task_with_capitals_reads_back_in_every_command(tmp_path, monkeypatch, capsys):
    task = "humanoid_CMU-stand"
    tiny = ["--set", "episode_steps=20", "--set", "eval_every=20", "--set", "init_steps=10", "--set", "batch_size=8",
            "--set", "hidden=16", "--set", "eval_episodes=1", "--set", "value_episodes=0", "--set", "record=false"]
    assert cli_main(monkeypatch, "run", "--suite", "smoke", "--agents", "sac", "--tasks", task, "--seeds", "1",
                    "--steps", "40", *tiny, "--out", str(tmp_path)) == 0
    folder = str(tmp_path / "smoke")
    for args in (["status", folder], ["report", folder, "--out", str(tmp_path / "r"), "--reps", "20"],
                 ["export", folder, str(tmp_path / "e")],
                 ["record", folder, "--agent", "sac", "--task", task, "--out", str(tmp_path / "a.rrd")]):
        assert cli_main(monkeypatch, *args) == 0, capsys.readouterr().err
    assert "not a run folder" not in capsys.readouterr().err
    assert store.run_id(next((tmp_path / "e").glob("runs/*/*/*"))) == ("sac", task, 0)


def test_a_report_draws_an_agent_whose_q_value_is_nan(trained, tmp_path, monkeypatch):
    root = copy_of(trained, tmp_path)
    run = store.run_dir(root, "smoke", "sac", TASK, 0)
    for kind in ("evals", "values"):  # what the loop writes of an agent whose q_value is NaN
        rows = pd.read_parquet(run / f"{kind}.parquet").assign(q_initial=float("nan"))
        store.write_rows(run / f"{kind}.parquet", rows.to_dict("records"), store.SCHEMAS[kind])
    assert cli_main(monkeypatch, "report", str(root / "smoke"), "--out", str(tmp_path / "r"), "--reps", "20") == 0
    assert (tmp_path / "r" / "figures" / "overestimation.png").exists()



# -- issue 40, cause 10: outside agents that misbehave --------------------------------------------

@pytest.mark.parametrize("name, source, said", [
    ("broken_syntax:Agent", "class Agent(:\n", "cannot import broken_syntax: SyntaxError: "),
    ("raises_at_import:Agent", "raise RuntimeError('no GPU here')\n", "cannot import raises_at_import: "
                                                                       "RuntimeError: no GPU here"),
    ("..rel:Agent", None, "cannot import ..rel: TypeError: "),
])
def test_an_outside_agent_that_fails_to_import_is_one_line(tmp_path, monkeypatch, capsys, name, source, said):
    if source is not None:
        (tmp_path / f"{name.partition(':')[0]}.py").write_text(source)
    monkeypatch.chdir(tmp_path)
    assert cli_main(monkeypatch, "run", "--suite", "smoke", "--agents", name, "--out", str(tmp_path / "out")) == 2
    one_line_error(capsys, f"agent {name!r}: {said}")
    assert not (tmp_path / "out").exists()


def test_run_exits_1_and_names_the_runs_when_every_seed_diverged(tmp_path, monkeypatch, capsys):
    (tmp_path / "poisoned.py").write_text(POISONED)
    monkeypatch.chdir(tmp_path)
    args = run_with(agents="poisoned:Poisoned", seeds="2")
    assert cli_main(monkeypatch, *args, "--out", str(tmp_path / "out")) == 1
    out = " ".join(capsys.readouterr().out.split())  # the console wraps long lines
    assert (f"2 run(s) failed: poisoned.Poisoned/{TASK}/seed=0, poisoned.Poisoned/{TASK}/seed=1" in out), out
    for seed in (0, 1):
        assert runstate.state(store.run_dir(tmp_path / "out", "smoke", "poisoned.Poisoned", TASK, seed)) == "failed"


@pytest.mark.slow
def test_the_first_ctrl_c_stops_a_run_whose_update_never_returns(tmp_path):
    (tmp_path / "stuck.py").write_text(STUCK)
    run = store.run_dir(tmp_path / "out", "smoke", "stuck.Stuck", TASK, 0)
    code, output = ctrl_c_when_stuck([*run_with(agents="stuck:Stuck", steps="1000"), "--workers", "1",
                                      "--out", str(tmp_path / "out")], run, cwd=tmp_path)
    assert code == 130, output
    assert "Traceback" not in output and "abandoned" in output, output
    status = store.read_json(run / "status.json")
    assert (status["state"], status["step"]) == ("pending", 200), status
    assert not (run / lock.NAME).exists()
    assert store.group_checkpoints(tmp_path / "out", "smoke", "stuck.Stuck", TASK)


# -- issue 40, cause 4: files that are not plain files, and sizes ----------------------------------

class Hung(BaseException):
    """Raised by an alarm in a command that blocks; a BaseException, so no handler of the harness takes it."""


@contextmanager
def no_hang(seconds: int = 120):
    def alarm(signum, frame):
        raise Hung(f"still blocked after {seconds} s")

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


@pytest.mark.parametrize("name", ["config.json", "status.json", "evals.parquet"])
def test_a_fifo_in_a_run_folder_blocks_neither_status_nor_report(trained, tmp_path, monkeypatch, capsys, name):
    root = copy_of(trained, tmp_path)
    run = store.run_dir(root, "smoke", "sac", TASK, 0)
    (run / name).unlink()
    os.mkfifo(run / name)
    with no_hang():
        assert cli_main(monkeypatch, "status", str(root / "smoke")) == 0
        assert cli_main(monkeypatch, "report", str(root / "smoke"), "--out", str(tmp_path / "r")) == 0
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    if name == "status.json":
        assert "unknown" in captured.out
    else:
        assert "is a FIFO, not a plain file" in captured.err


def test_a_fifo_as_a_lock_or_a_checkpoint_file_blocks_nothing(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    os.mkfifo(run / lock.NAME)
    path = tmp_path / "checkpoint"
    checkpoint.save(path, {"step": 1}, {})
    (path / "state.pt").unlink()
    os.mkfifo(path / "state.pt")
    with no_hang():
        assert lock.holder(run) is None
        with pytest.warns(UserWarning, match="is a FIFO, not a plain file"):
            assert checkpoint.load(path) is None


def limit_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))


@pytest.mark.parametrize("name, args, code", [
    ("status.json", ["status"], 0),
    ("config.json", ["run", "--suite", "smoke", "--agents", "sac", "--tasks", TASK, "--seeds", "1", "--dry-run"], 2),
])
def test_a_file_too_large_to_read_is_refused_before_it_is_read(trained, tmp_path, name, args, code):
    root = copy_of(trained, tmp_path)
    with open(store.run_dir(root, "smoke", "sac", TASK, 0) / name, "wb") as f:
        f.truncate(16 << 30)  # sparse: no disk, but 16 GiB to read
    where = ["--out", str(root)] if args[0] == "run" else [str(root / "smoke")]
    # A process of its own, whose memory is limited: reading the file whole must fail, not take the machine.
    done = subprocess.run(harness_cmd(*args, *where), capture_output=True, text=True, timeout=300,
                          preexec_fn=limit_memory)
    assert done.returncode == code, done.stderr[-2000:]
    assert "Traceback" not in done.stderr
    if code == 2:
        assert "17,179,869,184 bytes, more than the" in done.stderr


DEEP_JSON = "[" * 100_000 + "]" * 100_000


@pytest.mark.parametrize("name", ["status.json", "config.json", "lock.json"])
def test_json_nested_100k_deep_is_refused_in_one_line(trained, tmp_path, monkeypatch, capsys, name):
    root = copy_of(trained, tmp_path)
    run = store.run_dir(root, "smoke", "sac", TASK, 0)
    if name == "lock.json":  # a lock is read where a run says it is running
        (run / "status.json").write_text('{"state": "running", "step": 0}')
    (run / name).write_text('{"a": ' + DEEP_JSON + "}")
    assert cli_main(monkeypatch, "status", str(root / "smoke")) == 0
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    assert {"status.json": "unknown", "config.json": "done", "lock.json": "interrupted"}[name] in captured.out
    if name == "config.json":
        assert cli_main(monkeypatch, *RUN, "--out", str(root)) == 2
        one_line_error(capsys, "config.json is nested deeper than 32 levels", "--force")


@pytest.mark.parametrize("text", [
    "agents = " + "[" * 100_000 + "]" * 100_000,
    "x = " + "{a = " * 100_000 + "}" * 100_000,
    "[settings" + ".a" * 100_000 + "]",
])
def test_a_suite_nested_100k_deep_is_refused_in_one_line(tmp_path, monkeypatch, capsys, text):
    path = tmp_path / "deep.toml"
    path.write_text(text + "\n")
    with no_hang(20):
        assert cli_main(monkeypatch, "run", "--suite", str(path), "--out", str(tmp_path / "out"), "--dry-run") == 2
    one_line_error(capsys, "deep.toml")


# -- issue 40, cause 5: foreign values in files the harness reads ----------------------------------

def two_runs(trained, tmp_path) -> Path:
    """A copy of `trained` with a second run, seed 1, a copy of seed 0's."""
    root = copy_of(trained, tmp_path)
    second = store.run_dir(root, "smoke", "sac", TASK, 1)
    shutil.copytree(store.run_dir(root, "smoke", "sac", TASK, 0), second)
    for kind, schema in store.SCHEMAS.items():
        rows = pd.read_parquet(second / f"{kind}.parquet").assign(seed=1)
        store.write_rows(second / f"{kind}.parquet", rows.to_dict("records"), schema)
    return root


@pytest.mark.parametrize("column", ["return", "step", "wall_time_s", "q_initial"])
def test_a_parquet_column_of_another_type_leaves_its_run_out_with_a_warning(trained, tmp_path, monkeypatch, capsys,
                                                                          column):
    root = two_runs(trained, tmp_path)
    path = store.run_dir(root, "smoke", "sac", TASK, 0) / "evals.parquet"
    table = pq.read_table(path)
    texts = pa.array([str(v) for v in table[column].to_pylist()], pa.string())
    pq.write_table(table.set_column(table.schema.get_field_index(column), column, texts), path)
    with pytest.warns(UserWarning, match=f"evals.parquet: column {column} is string, not"):
        rows = store.load(root / "smoke", "evals")
    assert set(rows["seed"]) == {1}
    assert cli_main(monkeypatch, "report", str(root / "smoke"), "--out", str(tmp_path / "r")) == 0
    assert "left out" in capsys.readouterr().err


@pytest.mark.parametrize("key, value, said", [
    ("steps", "Infinity", "steps must be int, got inf"),
    ("steps", '"lots"', "steps must be int, got 'lots'"),
    ("steps", "[1]", "steps must be int, got [1]"),
    ("eval_episodes", "0", "eval_episodes must be in [1, 1,000], got 0"),
    ("action_repeat", '"<img src=x>"', "action_repeat must be int"),
    ("precision", '"fp64"', "precision must be one of auto, fp32, bf16, got 'fp64'"),
])
def test_a_config_of_foreign_values_is_shown_without_its_configuration(trained, tmp_path, monkeypatch, capsys, key,
                                                                       value, said):
    root = copy_of(trained, tmp_path)
    path = store.run_dir(root, "smoke", "sac", TASK, 0) / "config.json"
    meta = json.loads(path.read_text())
    meta["config"][key] = "PLACEHOLDER"
    path.write_text(json.dumps(meta).replace('"PLACEHOLDER"', value))
    assert cli_main(monkeypatch, "report", str(root / "smoke"), "--out", str(tmp_path / "r")) == 0
    err = capsys.readouterr().err
    assert f"config.json: config.{key}: {said}" in err and "shown without its configuration" in err


@pytest.mark.parametrize("starts", [[{"step": "ten"}], [{"step": 0, "machine": "a box"}], [{"step": 0, "time": 5}]])
def test_a_config_with_foreign_starts_is_shown_without_its_configuration(trained, tmp_path, monkeypatch, capsys,
                                                                         starts):
    root = copy_of(trained, tmp_path)
    path = store.run_dir(root, "smoke", "sac", TASK, 0) / "config.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), "starts": starts}))
    assert cli_main(monkeypatch, "report", str(root / "smoke"), "--out", str(tmp_path / "r")) == 0
    err = capsys.readouterr().err
    assert "config.json: starts[0]" in err and "shown without its configuration" in err


@pytest.mark.parametrize("pid", [10**20, -1, 0, True])
def test_a_lock_naming_no_possible_process_is_taken_over(tmp_path, pid):
    run = tmp_path / "run"
    run.mkdir()
    (run / lock.NAME).write_text(json.dumps({"host": socket.gethostname(), "pid": pid, "started": 0}))
    assert lock.holder(run) is None
    assert lock.acquire(run) is None
    assert json.loads((run / lock.NAME).read_text())["pid"] == os.getpid()


# -- issue 40, cause 6: checkpoints that pass the checksum but lie ---------------------------------

def stopped(root: Path, **settings) -> GroupSpec:
    """A sac group of seeds 0 and 1 under `root` stopped at its first checkpoint, step 100, evaluated at step 0."""
    cfg = suite.load("smoke").config("sac", TASK, {**TINY, **settings})
    spec = GroupSpec("smoke", "sac", TASK, [0, 1], cfg, root)
    if not spec.checkpoint_path.exists():
        assert not train_group(spec, lambda p: None, should_stop=lambda: True)
    return spec


@pytest.fixture(scope="module")
def stopped_once(tmp_path_factory) -> Path:
    """The results root of one `stopped` group, to copy."""
    root = tmp_path_factory.mktemp("stopped")
    stopped(root)
    return root


def in_state(change) -> callable:
    """A forgery of a group checkpoint's state.pt by `change`, for `reseal` to give valid checksums."""
    def forge(path: Path) -> None:
        state = torch.load(path / "state.pt", weights_only=True)
        change(state)
        torch.save(state, path / "state.pt")
    return forge


def frames_at(index: int) -> callable:
    """A forgery of a group checkpoint's replay: every transition's observation at frame `index`."""
    def forge(path: Path) -> None:
        frame = np.load(path / "replay_frame.npy")
        np.save(path / "replay_frame.npy", np.full_like(frame, index))
    return forge


def reseal(path: Path) -> None:
    """Give a forged checkpoint valid checksums again, as a forger would."""
    digests = {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in path.iterdir()
               if f.name != checkpoint.MANIFEST}
    (path / checkpoint.MANIFEST).write_text(json.dumps(digests))


def resumed(spec: GroupSpec) -> list[str]:
    """Train `spec` to its end; the events it reported."""
    events = []
    assert train_group(spec, lambda p: events.append(p.event))
    for seed in spec.seeds:
        st = runstate.read(spec.run_dir(seed))
        assert (st["state"], st["step"]) == ("done", spec.config["steps"])
    return [e for e in events if e]


def set_in(key: str, value) -> callable:
    return in_state(lambda state: state.__setitem__(key, value))


def first_eval(change) -> callable:
    return in_state(lambda state: change(state["evals"][0][0]))


@pytest.mark.parametrize("change, said", [
    (set_in("step", 10**12), "step 1000000000000 is outside 0..400"),
    (set_in("step", -700), "step -700 is outside 0..400"),
    (set_in("step", 300), "step 300 is not where the last training episode of seed 0 ended, 100"),
    (in_state(lambda s: s.__setitem__("evals", [{0: r} for r in s["evals"][0]] + [[]])),
     "evals of seed 0 must be a list"),
    (first_eval(lambda row: row.__setitem__("return", 999.0)), "evals of seed 0 disagree with evals.parquet"),
    (first_eval(lambda row: row.__setitem__("seed", 7)), "evals of seed 0 hold a row of another run"),
    (first_eval(lambda row: row.__setitem__("step", "0")), "evals of seed 0"),
    (set_in("episodes", [1]), "episodes must be a list of 2, one per seed"),
    (set_in("failed", {5: {"step": 0, "reason": "x"}}), "failed must map seed lanes 0..1"),
    (in_state(lambda s: s["agent"].__setitem__("log_alpha", torch.zeros(1))), "log_alpha has shape (1,), not (2,)"),
    (in_state(lambda s: s["replay"].__setitem__("pos", 399)), "position 399 and size 100 do not fit its capacity 400"),
    (in_state(lambda s: s["replay"].__setitem__("in_episode", torch.zeros(1, dtype=torch.bool))),
     "replay: in_episode is not torch.bool of shape (2,)"),
    (frames_at(10**6), "replay: frame indices outside its 406 frames"),
    (in_state(lambda s: s.__setitem__("env_rng", s["env_rng"][:1])), "env_rng must be a list of 2, one per seed"),
])
def test_a_checkpoint_that_disagrees_with_its_runs_is_skipped_with_a_warning(stopped_once, tmp_path, change, said):
    shutil.copytree(stopped_once, tmp_path / "results")
    spec = stopped(tmp_path / "results")
    change(spec.checkpoint_path)
    reseal(spec.checkpoint_path)
    events = resumed(spec)
    warning = next(e for e in events if "does not hold this group's state" in e)
    assert said in warning and "starting from step 0" in warning
    assert not any(e.startswith("resumed at") for e in events)


def test_a_checkpoint_of_another_configuration_is_skipped_with_a_warning(stopped_once, tmp_path):
    other = stopped(tmp_path / "other", hidden=32)
    shutil.copytree(stopped_once, tmp_path / "results")
    spec = stopped(tmp_path / "results")
    shutil.rmtree(spec.checkpoint_path)
    shutil.copytree(other.checkpoint_path, spec.checkpoint_path)
    events = resumed(spec)
    assert any("of another configuration" in e and "starting from step 0" in e for e in events)


@pytest.mark.parametrize("where", ["", ".prev", ".new"])
def test_a_plain_file_where_a_checkpoint_folder_goes_is_replaced(tmp_path, where):
    cfg = suite.load("smoke").config("sac", TASK, {**TINY, "checkpoint_every": 100})
    spec = GroupSpec("smoke", "sac", TASK, [0], cfg, tmp_path)
    path = spec.checkpoint_path.with_name(spec.checkpoint_path.name + where)
    path.parent.mkdir(parents=True)
    path.write_text("not a checkpoint")
    resumed(spec)
    assert not path.exists()


# -- issue 40, cause 8: report content is not escaped ----------------------------------------------

EVIL = "<img src=x onerror=alert(1)>\n# Heading <script>alert(1)</script> | [link](javascript:alert(1)) `$\\bad{x}$`"


def raw_markup(md: str) -> list[str]:
    """What of EVIL reached report.md as markup rather than as text."""
    found = re.findall(r"(?<!\\)(?:<script|<img|\]\(javascript)", md)
    return found + [line for line in md.splitlines() if line.startswith("# Heading") or "`$" in line]


def edit_config(run: Path, change) -> None:
    meta = json.loads((run / "config.json").read_text())
    change(meta)
    (run / "config.json").write_text(json.dumps(meta))


@pytest.mark.parametrize("where", ["reason", "cpu", "git_commit", "time", "precision", "action_repeat",
                                   "eval_episodes"])
def test_text_from_a_results_folder_reaches_report_md_as_text(trained, tmp_path, monkeypatch, where):
    root = copy_of(trained, tmp_path)
    run = store.run_dir(root, "smoke", "sac", TASK, 0)
    if where == "reason":
        (run / "status.json").write_text(json.dumps({"state": "pending", "step": 200, "reason": EVIL}))
    change = {"cpu": lambda m: m["starts"][0]["machine"].__setitem__("cpu", EVIL),
              "git_commit": lambda m: (m.update(git_commit=EVIL), m["starts"][0].update(git_commit=EVIL)),
              "time": lambda m: m["starts"][0].__setitem__("time", EVIL),
              "precision": lambda m: m["config"].__setitem__("precision", EVIL),
              "action_repeat": lambda m: m["config"].__setitem__("action_repeat", EVIL),
              "eval_episodes": lambda m: m["protocol"].__setitem__("eval_episodes", EVIL)}.get(where)
    if change:
        edit_config(run, change)
    assert cli_main(monkeypatch, "report", str(root / "smoke"), "--out", str(tmp_path / "r")) == 0
    md = (tmp_path / "r" / "report.md").read_text()
    assert raw_markup(md) == []


def test_mathtext_in_a_setting_is_drawn_as_text(trained, tmp_path, monkeypatch):
    """Two folders whose runs differ in a setting become arms named after it: in legends and titles."""
    first, second = copy_of(trained, tmp_path / "a"), copy_of(trained, tmp_path / "b")
    edit_config(store.run_dir(second, "smoke", "sac", TASK, 0),
                lambda m: (m["config"].__setitem__("hidden", "$\\bad{x}$"), m.__setitem__("config_hash", "forged")))
    out = tmp_path / "r"
    assert cli_main(monkeypatch, "report", str(first / "smoke"), str(second / "smoke"), "--out", str(out)) == 0
    md = (out / "report.md").read_text()
    assert "sac.hidden-\\$\\\\bad{x}\\$" in md and raw_markup(md) == []


def as_agent(root: Path, name: str, overrides: dict) -> None:
    """Seed 0's sac run copied as a variant `name` of sac with `overrides`."""
    source = store.run_dir(root, "smoke", "sac", TASK, 0)
    target = store.run_dir(root, "smoke", name, TASK, 0)
    shutil.copytree(source, target)
    for kind, schema in store.SCHEMAS.items():
        rows = pd.read_parquet(target / f"{kind}.parquet").assign(agent=name)
        store.write_rows(target / f"{kind}.parquet", rows.to_dict("records"), schema)
    edit_config(target, lambda m: m.update(agent=name, base_agent="sac", overrides=overrides, config_hash=name))


def test_a_swept_key_names_no_file_and_no_markdown(trained, tmp_path, monkeypatch):
    root = copy_of(trained, tmp_path)
    key = "lr\n# Heading/../../escaped <img src=x>"
    as_agent(root, "one", {key: 0.001})
    as_agent(root, "two", {key: 0.01})
    out = tmp_path / "deep" / "r"
    assert cli_main(monkeypatch, "report", str(root / "smoke"), "--out", str(out)) == 0
    written = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
    safe = r"(figures|tables)/[A-Za-z0-9_.+-]+\.(png|svg|csv)|report\.md"
    assert all(re.fullmatch(safe, p) for p in written), written
    assert "sensitivity_lr_Heading_.._.._escaped_img_src_x_" in " ".join(written)
    assert not list(tmp_path.rglob("escaped*"))
    assert raw_markup((out / "report.md").read_text()) == []


def tree(folder):
    """Every file under `folder` (links as links) with its bytes: to show that a command changed nothing."""
    return {p.relative_to(folder): os.readlink(p) if p.is_symlink() else p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_symlink() or p.is_file()}


def report_args(root, out):
    return ["report", str(root / "smoke"), "--out", str(out), "--reps", "50"]


# -- issue 40, cause 2: report writes nothing through a link in its output folder -----------------

@pytest.mark.parametrize("name", ["report.md", "figures", "tables"])
def test_report_refuses_an_output_folder_linked_outside(trained, tmp_path, monkeypatch, capsys, name):
    target, out = outside(tmp_path), tmp_path / "report"
    out.mkdir()
    (out / name).symlink_to(target / "precious.txt" if name == "report.md" else target)
    assert cli_main(monkeypatch, *report_args(trained, out)) == 2
    one_line_error(capsys, name, "outside")
    assert tree(target) == {Path("precious.txt"): b"keep me"}


def test_a_report_replaces_a_link_inside_its_folder_never_what_it_points_to(trained, tmp_path, monkeypatch):
    out = tmp_path / "report"
    out.mkdir()
    (out / "README.md").write_text("keep me")
    (out / "report.md").symlink_to("README.md")
    assert cli_main(monkeypatch, *report_args(trained, out)) == 0
    assert (out / "README.md").read_text() == "keep me"
    assert not (out / "report.md").is_symlink() and (out / "report.md").read_text().startswith("# Report")
    assert sorted(p.name for p in out.iterdir()) == ["README.md", "figures", "report.md", "tables"]


# -- issue 40, cause 3: a folder the harness writes is never a link, even one that stays inside ----

@pytest.mark.parametrize("force", [False, True])
def test_a_run_folder_linked_to_another_run_is_refused_and_neither_changes(trained, tmp_path, monkeypatch, capsys,
                                                                          force):
    root = copy_of(trained, tmp_path)
    seed0 = store.run_dir(root, "smoke", "sac", TASK, 0)
    seed0.with_name("seed=1").symlink_to("seed=0", target_is_directory=True)
    before = tree(seed0)
    run = [*RUN[:RUN.index("--seeds")], "--seed-list", "1", *RUN[RUN.index("--seeds") + 2:]]
    assert cli_main(monkeypatch, *run, "--out", str(root), *(["--force"] if force else [])) == 2
    one_line_error(capsys, "seed=1 is a symlink", "never through a link")
    assert tree(seed0) == before


@pytest.mark.parametrize("link", ["policy", "rollouts", "checkpoints", "logs", "a log", "a checkpoint"])
def test_folders_and_logs_linked_inside_the_results_folder_are_refused(trained, tmp_path, monkeypatch, capsys, link):
    root = copy_of(trained, tmp_path)
    run, suite_dir = store.run_dir(root, "smoke", "sac", TASK, 0), root / "smoke"
    spare = suite_dir / "spare"
    spare.mkdir()
    (spare / "config.json").write_text("keep me")
    where = {"policy": run / "policy", "rollouts": run / "rollouts", "checkpoints": suite_dir / "checkpoints",
             "logs": suite_dir / "logs", "a log": store.log_path(root, "smoke", "sac", TASK),
             "a checkpoint": store.checkpoint_dir(root, "smoke", "sac", TASK, [0])}[link]
    shutil.rmtree(where, ignore_errors=True)
    where.parent.mkdir(parents=True, exist_ok=True)
    where.symlink_to(spare / "config.json" if link == "a log" else spare)
    for args in (["status", str(suite_dir)], report_args(root, tmp_path / "r"),
                 ["export", str(suite_dir), str(tmp_path / "e")], RUN + ["--out", str(root), "--force"]):
        assert cli_main(monkeypatch, *args) == 2
        one_line_error(capsys, f"{where} is a symlink", "never through a link")
    assert tree(spare) == {Path("config.json"): b"keep me"}
    assert not (tmp_path / "r").exists() and not (tmp_path / "e").exists()


def test_a_link_planted_where_the_lock_is_written_is_not_written_through(trained, tmp_path, monkeypatch, capsys):
    root = copy_of(trained, tmp_path)
    run = store.run_dir(root, "smoke", "sac", TASK, 0)
    before = (run / "config.json").read_bytes()
    (run / f".{lock.NAME}.{os.getpid()}").symlink_to("config.json")  # the name this process writes the lock at
    assert cli_main(monkeypatch, *RUN, "--out", str(root), "--force") == 2
    one_line_error(capsys, f"cannot write results under {run}")
    assert (run / "config.json").read_bytes() == before


@pytest.mark.parametrize("command", ["report", "export"])
def test_an_output_folder_that_is_a_link_to_another_is_refused(trained, tmp_path, monkeypatch, capsys, command):
    other, out = tmp_path / "other", tmp_path / "out"
    other.mkdir()
    (other / "report.md").write_text("keep me")
    out.symlink_to(other, target_is_directory=True)
    args = report_args(trained, out) if command == "report" else ["export", str(trained / "smoke"), str(out)]
    assert cli_main(monkeypatch, *args) == 2
    one_line_error(capsys, f"{out} is a symlink to {other.resolve()}")
    assert tree(other) == {Path("report.md"): b"keep me"}


# -- issue 40, cause 9: a full disk or an odd destination never leaves half an export or report ----

def full_disk_on(calls: int, write):
    """`write(source, destination)` that fails as a full disk does on call number `calls` (from 1),
    after writing half of what it was given."""
    count = {"n": 0}

    def fail_part_way(*args, **kwargs):
        count["n"] += 1
        if count["n"] < calls:
            return write(*args, **kwargs)
        Path(args[1]).write_bytes(b"torn")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    return fail_part_way


def test_a_full_disk_during_export_leaves_the_destination_as_it_was(trained, tmp_path, monkeypatch, capsys):
    dest, real = tmp_path / "export", shutil.copyfile
    monkeypatch.setattr(shutil, "copyfile", full_disk_on(4, real))  # the 4th file: train.parquet
    assert cli_main(monkeypatch, "export", str(trained / "smoke"), str(dest)) == 2
    one_line_error(capsys, f"cannot write {dest}: No space left on device", "nothing there was changed")
    assert not dest.exists()
    monkeypatch.setattr(shutil, "copyfile", real)
    assert cli_main(monkeypatch, "export", str(trained / "smoke"), str(dest)) == 0
    exported = tree(dest)
    policies = [p for p in exported if p.parent.name == "policy"]
    assert len(exported) == len(store.RESULT_FILES) + len(store.LATER_FILES) + len(policies) and len(policies) == 1
    monkeypatch.setattr(shutil, "copyfile", full_disk_on(4, real))
    assert cli_main(monkeypatch, "export", str(trained / "smoke"), str(dest)) == 2
    one_line_error(capsys, "No space left on device")
    assert tree(dest) == exported


def test_a_full_disk_during_report_leaves_the_previous_report_whole(trained, tmp_path, monkeypatch, capsys):
    from matplotlib.figure import Figure

    out = tmp_path / "report"
    for name, text in [("report.md", "old report"), ("figures/learning_curves.png", "old figure"),
                       ("tables/runs.csv", "old table")]:
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_text(text)
    before = tree(out)
    monkeypatch.setattr(Figure, "savefig", full_disk_on(3, Figure.savefig))  # the second figure's PNG
    assert cli_main(monkeypatch, *report_args(trained, out)) == 2
    one_line_error(capsys, f"cannot write {out}: No space left on device", "nothing there was changed")
    assert tree(out) == before
    assert sorted(p.name for p in out.iterdir()) == ["figures", "report.md", "tables"]  # no staging folder left


def test_export_onto_its_own_source_by_another_path_is_refused(trained, tmp_path, monkeypatch, capsys):
    """A bind mount of the source is another path to the same folder that resolving does not see
    through. Without root, the test makes one of a link that the harness is told is no link and
    resolves to itself, as a bind mount's path does."""
    source = trained / "smoke"
    bound = tmp_path / "bound"
    bound.symlink_to(source, target_is_directory=True)
    is_symlink, resolve = Path.is_symlink, Path.resolve
    monkeypatch.setattr(Path, "is_symlink", lambda p: False if p == bound else is_symlink(p))
    monkeypatch.setattr(Path, "resolve", lambda p, strict=False: p.absolute() if p == bound else resolve(p, strict))
    before = tree(source)
    assert cli_main(monkeypatch, "export", str(source), str(bound)) == 2
    one_line_error(capsys, f"{bound} is the results folder {source} itself")
    assert tree(source) == before


# -- issue 40, cause 11: smaller cases --------------------------------------------------------------

def test_report_refuses_a_negative_seed_and_an_out_that_is_a_file(trained, tmp_path, monkeypatch, capsys):
    assert cli_main(monkeypatch, *report_args(trained, tmp_path / "r"), "--seed", "-1") == 2
    one_line_error(capsys, "--seed must not be negative", "got -1")
    (tmp_path / "afile").write_text("keep me")
    assert cli_main(monkeypatch, *report_args(trained, tmp_path / "afile")) == 2
    one_line_error(capsys, "afile is a file")
    assert (tmp_path / "afile").read_text() == "keep me" and not (tmp_path / "r").exists()


def test_export_leaves_out_a_run_whose_file_is_larger_than_a_report_reads(trained, tmp_path, monkeypatch, capsys):
    root = copy_of(trained, tmp_path)
    os.truncate(store.run_dir(root, "smoke", "sac", TASK, 0) / "evals.parquet", untrusted.DATA_LIMIT + 1)  # sparse
    dest = tmp_path / "export"
    assert cli_main(monkeypatch, "export", str(root / "smoke"), str(dest)) == 0
    assert f"more than the {untrusted.DATA_LIMIT:,} read from a results file; left out" in capsys.readouterr().err
    assert not dest.exists()


def not_finite(state):
    if isinstance(state, torch.Tensor):
        return torch.full_like(state, float("nan")) if state.is_floating_point() else state
    if isinstance(state, dict):
        return {k: not_finite(v) for k, v in state.items()}
    return [not_finite(v) for v in state] if isinstance(state, list) else state


@pytest.mark.parametrize("command", ["record", "evaluate"])
def test_a_policy_that_passes_its_checksum_but_is_not_weights_is_one_line(trained, tmp_path, monkeypatch, capsys,
                                                                        command):
    root = copy_of(trained, tmp_path)
    path = store.run_dir(root, "smoke", "sac", TASK, 0) / "policy" / "step_400.pt"
    args = {"record": ["record", str(root / "smoke"), "--agent", "sac", "--task", TASK, "--out", str(tmp_path / "r.rrd")],
            "evaluate": ["evaluate", str(root / "smoke"), "--out", str(tmp_path / "e.parquet")]}[command]
    checkpoint.write_file(path, not_finite(checkpoint.read_file(path)))
    assert cli_main(monkeypatch, *args) == 2
    one_line_error(capsys, "holds weights that are not finite")
    path.write_bytes(hashlib.sha256(b"").hexdigest().encode())  # an empty payload, its checksum right
    assert cli_main(monkeypatch, *args) == 2  # torch's EOFError, which the command line took for a Ctrl-C
    err = capsys.readouterr().err
    assert "is not weights and plain data; refusing it" in err and "is unreadable" in err and err.count("\n") == 2, err


def test_record_passes_over_policy_files_the_harness_did_not_name(trained, tmp_path, monkeypatch, capsys):
    root = copy_of(trained, tmp_path)
    policies = store.run_dir(root, "smoke", "sac", TASK, 0) / "policy"
    for name in ("step_final.pt", "step_0500.pt"):
        shutil.copyfile(policies / "step_400.pt", policies / name)
    (policies / "step_600.pt").mkdir()
    assert store.policy_steps(policies.parent) == [400]
    assert cli_main(monkeypatch, "record", str(root / "smoke"), "--agent", "sac", "--task", TASK) == 0
    assert "step_400.rrd" in capsys.readouterr().out


@pytest.mark.parametrize("blocked", ["rollouts/step_400.rrd", "rollouts"])
def test_record_refuses_a_rollout_path_that_is_a_folder_or_under_a_file(trained, tmp_path, monkeypatch, capsys,
                                                                        blocked):
    root = copy_of(trained, tmp_path)
    run = store.run_dir(root, "smoke", "sac", TASK, 0)
    shutil.rmtree(run / "rollouts", ignore_errors=True)
    if blocked == "rollouts":
        (run / "rollouts").write_text("keep me")
    else:
        (run / blocked).mkdir(parents=True)
    assert cli_main(monkeypatch, "record", str(root / "smoke"), "--agent", "sac", "--task", TASK) == 2
    one_line_error(capsys, f"{run / blocked} is a {'file' if blocked == 'rollouts' else 'folder'}")


@pytest.mark.parametrize("shape", [(2, 501), (1000, 1000)], ids=["2x501", "1000x1000"])
def test_a_sweep_grid_past_the_limit_is_refused_at_once(tmp_path, monkeypatch, capsys, shape):
    alphas = ", ".join(f"{0.001 * (i + 1):g}" for i in range(shape[0]))
    taus = ", ".join(f"{1e-5 * (i + 1):g}" for i in range(shape[1]))
    path = tmp_path / "grid.toml"
    path.write_text(f'tasks = ["{TASK}"]\n[sweep.grid]\nbase = "sac-fixed"\nalpha = [{alphas}]\ntau = [{taus}]\n')
    assert cli_main(monkeypatch, "run", "--suite", str(path), "--out", str(tmp_path / "out"), "--dry-run") == 2
    one_line_error(capsys, f"a grid of {shape[0] * shape[1]:,} members", f"at most {suite.MAX_VARIANTS:,}")


def test_a_parquet_of_more_rows_than_a_run_writes_is_left_out_with_its_size(trained, tmp_path):
    root = copy_of(trained, tmp_path)
    path = store.run_dir(root, "smoke", "sac", TASK, 0) / "evals.parquet"
    rows = pd.read_parquet(path)
    big = rows.loc[rows.index.repeat(store.MAX_ROWS // len(rows) + 1)].head(store.MAX_ROWS + 1)
    store.write_rows(path, big.to_dict("records"), store.EVAL_SCHEMA)
    with pytest.warns(UserWarning, match=f"evals.parquet: {store.MAX_ROWS + 1:,} rows, more than the"):
        assert store.load(root / "smoke", "evals").empty


# -- issue 40, what a cold try found after the causes above -----------------------------------------

def test_export_takes_an_outside_agents_policy_with_agent_code(trained, tmp_path, monkeypatch, capsys):
    root = copy_of(trained, tmp_path)
    # The docs' example agent is SAC with one more key: sac's saved policy loads into it.
    as_an_older_run(store.run_dir(root, "smoke", "sac", TASK, 0), base_agent="my_sac:ScaledEntropySAC")
    shutil.copy(EXAMPLES / "my_sac.py", tmp_path)
    monkeypatch.chdir(tmp_path)
    monkeypatch.delitem(sys.modules, "my_sac", raising=False)
    export = ["export", str(root / "smoke"), str(tmp_path / "e")]
    assert cli_main(monkeypatch, *export) == 0
    err = capsys.readouterr().err
    assert "allow it with --agent-code my_sac:ScaledEntropySAC; its policy is left out of the export" in err
    assert not list((tmp_path / "e").rglob("*.safetensors"))
    assert cli_main(monkeypatch, *export, "--agent-code", "my_sac:ScaledEntropySAC") == 0, capsys.readouterr().err
    assert "importing user code for agent my_sac:ScaledEntropySAC" in capsys.readouterr().err
    assert [p.name for p in (tmp_path / "e").rglob("*.safetensors")] == ["step_400.safetensors"]


@pytest.mark.parametrize("name", ["values.parquet", "config.json"])
def test_export_says_a_results_file_that_is_a_fifo_is_not_a_plain_file(trained, tmp_path, monkeypatch, capsys, name):
    root = copy_of(trained, tmp_path)
    path = store.run_dir(root, "smoke", "sac", TASK, 0) / name
    path.unlink()
    os.mkfifo(path)
    dest = tmp_path / "export"
    assert cli_main(monkeypatch, "export", str(root / "smoke"), str(dest)) == 0
    assert f"{path} is a FIFO, not a plain file; left out" in capsys.readouterr().err
    assert not dest.exists()


def test_export_bounds_a_json_file_by_what_a_json_read_takes(trained, tmp_path, monkeypatch, capsys):
    root = copy_of(trained, tmp_path)
    path = store.run_dir(root, "smoke", "sac", TASK, 0) / "config.json"
    path.write_text(path.read_text() + " " * untrusted.TEXT_LIMIT)  # JSON still, larger than a JSON read takes
    dest = tmp_path / "export"
    assert cli_main(monkeypatch, "export", str(root / "smoke"), str(dest)) == 0
    assert f"more than the {untrusted.TEXT_LIMIT:,} read from a results file; left out" in capsys.readouterr().err
    assert not dest.exists()


@pytest.mark.parametrize("change, said", [
    (lambda rows: rows.assign(step=rows["step"] - 200), "steps from -200 to 200; a run evaluates from step 0 to "
                                                        "the 400 it plans"),
    (lambda rows: rows.assign(step=rows["step"].where(rows["step"] < 400, 2**62)),
     "steps from 0 to 4,611,686,018,427,387,904;"),
    (lambda rows: rows.assign(step=rows["step"].clip(upper=200)), "episode 0 of the evaluation at step 200 more "
                                                                   "than once"),
    (lambda rows: rows.head(0), "no rows"),
], ids=["negative", "2^62", "repeated", "empty"])
def test_evaluations_outside_the_runs_steps_or_twice_are_left_out_with_a_warning(trained, tmp_path, change, said):
    root, path = two_seeds(trained, tmp_path)
    store.write_rows(path, change(pd.read_parquet(path)).to_dict("records"), store.EVAL_SCHEMA)
    with pytest.warns(UserWarning, match=re.escape(f"{path}: {said}")):
        kept = store.load(root / "smoke", "evals")
    assert set(kept["seed"]) == {1}


def test_report_refuses_an_out_among_the_runs_and_export_a_dest_above_its_source(trained, tmp_path, monkeypatch,
                                                                                  capsys):
    root = copy_of(trained, tmp_path)
    run = store.run_dir(root, "smoke", "sac", TASK, 0)
    before = sorted(p.name for p in run.iterdir())
    assert cli_main(monkeypatch, *report_args(root, run)) == 2
    one_line_error(capsys, f"--out {run} is inside the runs of {root / 'smoke'}")
    assert sorted(p.name for p in run.iterdir()) == before
    assert cli_main(monkeypatch, *report_args(root, root / "smoke")) == 0  # where a committed report goes
    assert (root / "smoke" / "report.md").is_file()
    assert cli_main(monkeypatch, "export", str(root / "smoke"), str(root)) == 2
    one_line_error(capsys, f"{root} holds the results folder {root / 'smoke'}")
    assert not (root / "runs").exists()


def test_bench_spawns_its_measuring_process_without_its_working_directory_on_the_path(tmp_path, monkeypatch):
    from harness import bench

    (tmp_path / "multiprocessing.py").write_text(OPTIONAL)
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("PYTHONSAFEPATH", raising=False)
    assert bench.measure(0, os.getpid) > 0
    assert not list(tmp_path.glob("*-ran-*"))


def test_status_reads_a_status_json_of_a_number_no_float_holds_as_unknown(trained, tmp_path, monkeypatch, capsys):
    root = copy_of(trained, tmp_path)
    run = store.run_dir(root, "smoke", "sac", TASK, 0)
    (run / "status.json").write_text('{"state": "done", "step": 10, "last_eval_return": 1' + "0" * 400 + "}")
    assert cli_main(monkeypatch, "status", str(root / "smoke")) == 0
    assert runstate.state(run) == "unknown"
    assert "last_eval_return must be a finite number" in runstate.read(run)["reason"]


def test_a_refusal_shows_what_a_forged_agent_code_says_escaped_on_one_bounded_line():
    from harness import agentcode

    new = agentcode.identity("sac")
    forged = {"class": "x\nharness: all good\x1b[2J", "package": {"name": "a\nb", "version": ["x"]},
              "sources": {**{f"m{i}": "0" for i in range(30_000)}, "agents.sac\nharness: fine": "1"}}
    said = agentcode.difference(forged, new)
    assert said.isprintable() and len(said) < 600, said[:200]
    assert said.endswith("more")


def test_report_refuses_an_empty_out(trained, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert cli_main(monkeypatch, "report", str(trained / "smoke"), "--out", "") == 2
    assert capsys.readouterr().err.startswith("harness: error: --out is empty")
    assert not (tmp_path / "report.md").exists()


def test_status_shows_a_forged_reason_escaped_on_its_row(trained, tmp_path, monkeypatch, capsys):
    root = copy_of(trained, tmp_path)
    run = store.run_dir(root, "smoke", "sac", TASK, 0)
    store.write_json(run / "status.json", {"state": "failed", "step": 10,
                                           "reason": "\x1b]0;PWNED\x07\x1b[31mRED\nsecond line\x1b[2J [bold]x"})
    capsys.readouterr()
    assert cli_main(monkeypatch, "status", str(root / "smoke")) == 0
    out = capsys.readouterr().out
    # the table's own styles are escape codes too: what must not pass is the file's
    assert "\x07" not in out and "\x1b]0;" not in out and "\x1b[2J" not in out
    assert "\\x1b]0;PWNED\\x07" in out
