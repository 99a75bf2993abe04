"""Runs survive being killed, resume exactly, and never lose or corrupt a result.

Real processes, real signals, real files: a harness that is to be killed is started as a
subprocess in its own session (the signals are the point) and killed the way a user or the
machine would kill it; what runs after it (the same command again, `status`) runs through
conftest's cli_main.
"""

import io
import json
import os
import pickle
import shlex
import signal
import subprocess
import sys
import time
import tracemalloc

import numpy as np
import pandas as pd
import pytest
import torch

from conftest import cli_main, harness_cmd
from harness import checkpoint, lock, runstate, store, suite
from harness.loop import GroupSpec, train_group
from harness.planning import plan

RUN = ["run", "--suite", "smoke", "--agents", "sac", "--tasks", "cartpole-swingup", "--seeds", "2",
       "--steps", "1500", "--workers", "1", "--set", "eval_every=300", "--set", "episode_steps=100",
       "--set", "init_steps=200", "--set", "hidden=32", "--set", "batch_size=32", "--set", "precision=fp32",
       # A replay of 500 transitions wraps at step 500, before the first checkpoint (600): every
       # resume below restores a buffer that has wrapped.
       "--set", "replay_size=500"]


def start(out, ignore_sigint: bool = False) -> subprocess.Popen:
    """`ignore_sigint`: start it the way a shell starts a background job (`harness run ... &`)."""
    preexec = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if ignore_sigint else None
    return subprocess.Popen(harness_cmd(*RUN, "--out", str(out)), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True, preexec_fn=preexec)


def runs(out):
    return [store.run_dir(out, "smoke", "sac", "cartpole-swingup", s) for s in (0, 1)]


def wait_for_checkpoint(out, proc, min_step: int) -> None:
    """Until a checkpoint past `min_step` exists (the run is well under way)."""
    deadline = time.time() + 300
    while time.time() < deadline:
        status = store.read_json(runs(out)[0] / "status.json") or {}
        if list((out / "smoke" / "checkpoints").glob("*seeds=0,1")) and status.get("step", 0) >= min_step:
            return
        assert proc.poll() is None, proc.stdout.read()
        time.sleep(0.1)
    raise AssertionError("no checkpoint appeared")


def evals(out) -> list[pd.DataFrame]:
    return [pd.read_parquet(r / "evals.parquet").drop(columns="wall_time_s") for r in runs(out)]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("reference")
    with pytest.MonkeyPatch.context() as mp:
        assert cli_main(mp, *RUN, "--out", str(out)) == 0
    return evals(out)


@pytest.mark.slow
def test_sigkill_then_same_command_resumes_exactly(tmp_path, reference, monkeypatch, capsys):
    proc = start(tmp_path)
    wait_for_checkpoint(tmp_path, proc, 600)
    os.killpg(proc.pid, signal.SIGKILL)  # the process and its workers, like pulling the plug
    proc.wait()
    time.sleep(1.0)
    assert store.read_json(runs(tmp_path)[0] / "status.json")["state"] != "done"
    assert cli_main(monkeypatch, "status", str(tmp_path / "smoke")) == 0
    assert "2 interrupted" in capsys.readouterr().out
    from harness.report.merge import read_runs  # the report sees the same state as `status`
    assert list(read_runs(tmp_path / "smoke")["state"]) == ["interrupted", "interrupted"]

    assert cli_main(monkeypatch, *RUN, "--out", str(tmp_path)) == 0
    printed = capsys.readouterr().out
    assert "resumed at step" in printed and "resumed at step 0" not in printed
    for resumed, uninterrupted in zip(evals(tmp_path), reference):
        pd.testing.assert_frame_equal(resumed, uninterrupted, check_exact=True)
    assert not list((tmp_path / "smoke" / "checkpoints").iterdir())
    # Both stretches of the run are on record, the second starting where the checkpoint was.
    starts = store.read_json(runs(tmp_path)[0] / "config.json")["starts"]
    assert [s["step"] > 0 for s in starts] == [False, True]
    assert all(s["git_commit"] and s["machine"]["cores"] and s["torch_threads"] == 1 for s in starts)


@pytest.mark.slow
@pytest.mark.parametrize("how", ["ctrl-c", "sigint to a background job", "sigterm"])
def test_ctrl_c_or_sigterm_checkpoints_and_leaves_runs_resumable(tmp_path, reference, how, monkeypatch):
    proc = start(tmp_path, ignore_sigint=how == "sigint to a background job")
    wait_for_checkpoint(tmp_path, proc, 300)
    if how != "sigterm":
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal sends to the foreground group
    else:
        os.kill(proc.pid, signal.SIGTERM)  # what a scheduler or `kill` sends, to the main process only
    output, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, output
    assert "run the same command again to resume" in output
    for run in runs(tmp_path):
        status = json.loads((run / "status.json").read_text())
        assert status["state"] == "pending" and "interrupted at step" in status["reason"]
        assert not (run / lock.NAME).exists()
    assert list((tmp_path / "smoke" / "checkpoints").glob("*seeds=0,1"))

    assert cli_main(monkeypatch, *RUN, "--out", str(tmp_path)) == 0
    for resumed, uninterrupted in zip(evals(tmp_path), reference):
        pd.testing.assert_frame_equal(resumed, uninterrupted, check_exact=True)


@pytest.mark.slow
def test_a_stop_starts_none_of_the_queued_groups(tmp_path):
    # One worker, two groups: the pool has already handed td3's group to the worker's queue.
    two_groups = [a if a != "sac" else "sac,td3" for a in RUN]
    proc = subprocess.Popen(harness_cmd(*two_groups, "--out", str(tmp_path)), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    wait_for_checkpoint(tmp_path, proc, 300)
    os.kill(proc.pid, signal.SIGTERM)
    output, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, output
    for seed in (0, 1):
        td3 = store.run_dir(tmp_path, "smoke", "td3", "cartpole-swingup", seed)
        assert not (td3 / "evals.parquet").exists(), output
        assert store.read_json(td3 / "status.json")["step"] == 0
    assert "td3/cartpole-swingup: eval" not in output


@pytest.mark.slow
def test_second_process_never_trains_a_locked_run(tmp_path, monkeypatch, capsys):
    proc = start(tmp_path)
    try:
        wait_for_checkpoint(tmp_path, proc, 0)
        assert cli_main(monkeypatch, *RUN, "--out", str(tmp_path)) == 0  # this process is the second
        printed = capsys.readouterr().out
        assert "0 run groups to train" in " ".join(printed.split())
        assert printed.count(f"being trained by pid {proc.pid}") == 2
        assert all((run / lock.NAME).stat().st_mode & 0o111 == 0 for run in runs(tmp_path))
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def test_stale_lock_of_a_dead_process_is_taken_over(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    run = tmp_path / "run"
    run.mkdir()
    (run / lock.NAME).write_text(json.dumps({"host": os.uname().nodename, "pid": dead.pid, "started": 0}))
    assert lock.holder(run) is None
    assert lock.acquire(run) is None
    assert json.loads((run / lock.NAME).read_text())["pid"] == os.getpid()
    lock.release(run)
    assert not (run / lock.NAME).exists()


def test_each_transition_writes_what_its_event_knows_and_keeps_what_it_does_not_apply_to(tmp_path):
    run = tmp_path / "run"

    def status() -> dict:
        written = store.read_json(run / "status.json")
        assert written.pop("updated")
        return written

    runstate.queue(run)
    assert status() == {"state": "pending", "step": 0}
    runstate.start(run, 200)
    assert status() == {"state": "running", "step": 200}
    runstate.progress(run, 400, 12.5)
    assert status() == {"state": "running", "step": 400, "last_eval_return": 12.5}
    runstate.stop(run, 600, None)
    assert status() == {"state": "pending", "step": 600, "reason": "interrupted at step 600; run again to resume",
                        "last_eval_return": None}
    runstate.queue(run)  # planned again: the stop's reason and evaluation are the last state's
    assert status() == {"state": "pending", "step": 600}
    runstate.fail(run, 650, "diverged at step 650: non-finite actions", 3.0)
    runstate.crash(run, "RuntimeError: later")  # the group's crash after a seed diverged
    assert status() == {"state": "failed", "step": 650, "reason": "diverged at step 650: non-finite actions",
                        "last_eval_return": 3.0}
    runstate.start(run, 600)
    runstate.crash(run, "RuntimeError: boom")
    assert status() == {"state": "failed", "step": 600, "reason": "RuntimeError: boom"}
    runstate.release(run)  # only a run that says running goes back
    assert status()["state"] == "failed"
    for held in (True, False):
        runstate.start(run, 800)
        if held:
            assert lock.acquire(run) is None
        assert runstate.state(run) == ("running" if held else "interrupted")
        runstate.release(run)
        lock.release(run)
        assert status() == {"state": "pending", "step": 800, "reason": "interrupted; run again to resume"}
    runstate.finish(run, 1000, 7.5)
    runstate.release(run)
    assert status() == {"state": "done", "step": 1000, "last_eval_return": 7.5}


def whole(array: checkpoint.NpyFile) -> np.ndarray:
    out = np.empty(array.shape, array.dtype)
    for lane in range(array.shape[0]):
        array.read_lane(lane, out[lane])
    return out


def test_corrupt_or_torn_checkpoint_falls_back_to_the_previous_one(tmp_path):
    path = tmp_path / "group"
    checkpoint.save(path, {"step": 1}, {"replay_obs": torch.ones(2, 3)})
    checkpoint.save(path, {"step": 2}, {"replay_obs": torch.zeros(2, 3)})
    state, arrays = checkpoint.load(path)
    assert state["step"] == 2 and np.array_equal(whole(arrays["replay_obs"]), np.zeros((2, 3)))
    npy = path / "replay_obs.npy"
    blob = bytearray(npy.read_bytes())
    blob[-1] ^= 0xFF  # one flipped bit in the replay
    npy.write_bytes(bytes(blob))
    with pytest.warns(UserWarning, match="corrupt"):
        state, arrays = checkpoint.load(path)
    assert state["step"] == 1 and np.array_equal(whole(arrays["replay_obs"]), np.ones((2, 3)))
    (path / "state.pt").write_bytes((path / "state.pt").read_bytes()[:50])  # torn mid-write
    with pytest.warns(UserWarning, match="corrupt"):
        assert checkpoint.load(path)[0]["step"] == 1
    (path / "manifest.json").unlink()  # never finished
    with pytest.warns(UserWarning, match="corrupt or incomplete"):
        assert checkpoint.load(path)[0]["step"] == 1


def test_saving_writes_the_replay_without_copying_it(tmp_path):
    big = torch.zeros(4, 5_000_000)  # 80 MB, of which 60 MB are written
    peak = {}
    tracemalloc.start()
    checkpoint.save(tmp_path / "group", {"step": 1}, {"replay_obs": big[:, :3_750_000]})
    peak["bytes"] = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    # numpy streams a strided view through a buffer of at most 16 MB, whatever the replay's size
    assert peak["bytes"] < 20_000_000
    assert checkpoint.load(tmp_path / "group")[1]["replay_obs"].shape == (4, 3_750_000)


class Exploit:
    """Unpickled, it runs a shell command that creates `marker`."""

    def __init__(self, marker) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {shlex.quote(str(self.marker))}",))


@pytest.mark.parametrize("kind", ["group", "policy"])
def test_checkpoint_with_code_is_refused_not_run(tmp_path, kind):
    import hashlib

    marker = tmp_path / "exploit-ran"
    if kind == "group":
        path = tmp_path / "group"
        checkpoint.save(path, {"step": 1}, {})
        torch.save({"step": 1, "x": Exploit(marker)}, path / "state.pt")
        digests = {"state.pt": hashlib.sha256((path / "state.pt").read_bytes()).hexdigest()}
        (path / "manifest.json").write_text(json.dumps(digests))  # a valid checksum: the attacker made it
        with pytest.warns(UserWarning, match="refusing"):
            assert checkpoint.load(path) is None
    else:
        buffer = io.BytesIO()
        torch.save({"step": 1, "x": Exploit(marker)}, buffer, pickle_protocol=pickle.DEFAULT_PROTOCOL)
        payload = buffer.getvalue()
        path = tmp_path / "step_1.pt"
        path.write_bytes(hashlib.sha256(payload).hexdigest().encode() + payload)
        with pytest.warns(UserWarning, match="refusing"):
            assert checkpoint.read_file(path) is None
    assert not marker.exists()


FULL_DISK = """
import resource, signal, sys
from harness import store
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))  # writes past 4 KiB now fail (EFBIG)
rows = [{"agent": "sac", "task": "t", "seed": 0, "step": i, "episode": 0, "return": float(i)} for i in range(5000)]
try:
    store.write_rows(__import__("pathlib").Path(sys.argv[1]), rows, store.EVAL_SCHEMA)
except OSError as e:
    print("write failed:", e.strerror)
"""


def test_a_failed_write_leaves_the_previous_file_intact(tmp_path):
    path = tmp_path / "evals.parquet"
    rows = [{"agent": "sac", "task": "t", "seed": 0, "step": 0, "episode": 0, "return": 1.5}]
    store.write_rows(path, rows, store.EVAL_SCHEMA)
    before = path.read_bytes()
    result = subprocess.run([sys.executable, "-c", FULL_DISK, str(path)], capture_output=True, text=True, timeout=120)
    assert "write failed" in result.stdout, result.stdout + result.stderr
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["evals.parquet"]  # no temporary file left


@pytest.mark.slow
def test_a_diverging_seed_fails_alone_and_retry_failed_picks_it(tmp_path, monkeypatch):
    from agents.sac import SAC

    original = SAC.update
    calls = {"n": 0}

    def poisoned(self, batch):
        calls["n"] += 1
        if calls["n"] == 150:  # blow up seed 1's actor at update 150
            with torch.no_grad():
                self.actor.net[0].weight[1].fill_(float("nan"))
        return original(self, batch)

    monkeypatch.setattr(SAC, "update", poisoned)
    settings = {"steps": 600, "eval_every": 200, "eval_episodes": 1, "episode_steps": 100, "init_steps": 100,
                "hidden": 32, "batch_size": 32, "precision": "fp32"}
    cfg = suite.load("smoke").config("sac", "cartpole-swingup", settings)
    train_group(GroupSpec("smoke", "sac", "cartpole-swingup", [0, 1], cfg, tmp_path), lambda p: None)
    good, bad = runs(tmp_path)
    assert store.read_json(good / "status.json")["state"] == "done"
    assert pd.read_parquet(good / "evals.parquet")["step"].max() == 600
    assert np.isfinite(pd.read_parquet(good / "train.parquet")["critic_loss"].dropna()).all()
    status = store.read_json(bad / "status.json")
    # update 150 happens at step 250 (updates start after 100 random steps); its next action is NaN
    assert status["state"] == "failed" and status["reason"] == "diverged at step 250: non-finite actions"
    assert pd.read_parquet(bad / "evals.parquet")["step"].max() == 200
    assert not (bad / "policy").exists()

    s = suite.load("smoke")
    retry = plan(s, [0, 1], ["sac"], ["cartpole-swingup"], settings, tmp_path, force=False, retry_failed=True,
                 device="cpu")
    assert [g.seeds for g in retry.groups] == [[1]]
    normal = plan(s, [0, 1], ["sac"], ["cartpole-swingup"], settings, tmp_path, force=False, retry_failed=False,
                  device="cpu")
    assert normal.groups == [] and any("failed (use --retry-failed)" in line for line in normal.skipped)


def test_a_replay_array_of_python_objects_is_refused(tmp_path):
    import hashlib

    path, marker = tmp_path / "group", tmp_path / "exploit-ran"
    checkpoint.save(path, {"step": 1}, {"replay_obs": torch.ones(2, 3)})
    np.save(path / "replay_obs.npy", np.array([[Exploit(marker)]], dtype=object), allow_pickle=True)
    digests = {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in path.iterdir() if f.name != "manifest.json"}
    (path / "manifest.json").write_text(json.dumps(digests))
    with pytest.warns(UserWarning, match="refusing"):
        assert checkpoint.load(path) is None
    assert not marker.exists()


def test_an_older_checkpoint_format_is_a_clear_error(tmp_path):
    from harness import groupstate
    from harness.errors import UserError
    from harness.loop import RunGroup

    cfg = suite.load("smoke").config("sac", "cartpole-swingup", {"steps": 400, "hidden": 16, "precision": "fp32"})
    group = RunGroup(GroupSpec("smoke", "sac", "cartpole-swingup", [0], cfg, tmp_path), lambda p: None)
    checkpoint.save(group.spec.checkpoint_path, {"config_hash": group.hash, "step": 100}, {})
    with pytest.raises(UserError, match="older harness .checkpoint format 1"):
        groupstate.load(group)
