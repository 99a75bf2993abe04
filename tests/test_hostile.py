"""Hostile and broken inputs: a results folder cannot reach outside itself, values that cannot be
right are refused before anything trains, and broken files are named in one line, never a
traceback. Grouped by class, as the red-team pass that found them."""

import errno
import json
import multiprocessing as mp
import os
import resource
import shutil
import signal
import subprocess
from pathlib import Path

import pandas as pd
import pytest

from conftest import cli_main, harness_cmd
from harness import checkpoint, lock, runstate, store, suite
from harness.loop import CHECKPOINT_FORMAT, GroupSpec, train_group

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

def test_a_truncated_parquet_is_left_out_of_the_report_with_a_warning(trained, tmp_path):
    root = copy_of(trained, tmp_path)
    second = store.run_dir(root, "smoke", "sac", TASK, 1)
    shutil.copytree(store.run_dir(root, "smoke", "sac", TASK, 0), second)
    evals = pd.read_parquet(second / "evals.parquet").assign(seed=1)
    store.write_rows(second / "evals.parquet", evals.to_dict("records"), store.EVAL_SCHEMA)
    path = store.run_dir(root, "smoke", "sac", TASK, 0) / "evals.parquet"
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
    ('{"state": "done", "step": 1, "last_eval_return": "high"}', "last_eval_return must be a number"),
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
        from harness import report
        assert list(report.read_runs(root / "smoke")["state"]) == ["done"]


def test_a_policy_that_does_not_fit_its_config_is_one_line(trained, tmp_path, monkeypatch, capsys):
    root = copy_of(trained, tmp_path)
    run = store.run_dir(root, "smoke", "sac", TASK, 0)
    meta = json.loads((run / "config.json").read_text())
    meta["config"]["hidden"] = 64
    (run / "config.json").write_text(json.dumps(meta))
    assert cli_main(monkeypatch, "record", str(root / "smoke"), "--agent", "sac", "--task", TASK) == 2
    one_line_error(capsys, "does not fit", "config.json")


def test_export_leaves_out_a_done_run_without_its_files_and_refuses_a_file(trained, tmp_path, monkeypatch, capsys):
    root = copy_of(trained, tmp_path)
    (store.run_dir(root, "smoke", "sac", TASK, 0) / "train.parquet").unlink()
    dest = tmp_path / "export"
    assert cli_main(monkeypatch, "export", str(root / "smoke"), str(dest)) == 0
    captured = capsys.readouterr()
    assert "harness: warning:" in captured.err and "has no train.parquet; left out" in captured.err
    assert "copied 0 done runs" in captured.out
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
    assert len(exported) == len(store.RESULT_FILES) + len(store.LATER_FILES)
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
