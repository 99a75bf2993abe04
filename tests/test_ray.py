"""The Ray executor end to end: a real Ray head on this machine, the harness as a subprocess.

One head (2 CPUs, token authentication with a token of its own) serves the whole module, since
starting Ray takes seconds. It runs in its own session, so teardown kills exactly its processes.
Every `harness run --executor ray` is a process of its own: a Ray driver is process-wide state
(`ray.init`, the head's token in its environment) that pytest's process must not keep, and some
tests kill it. Only the local reference run goes through conftest's cli_main.
"""

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import pytest

from conftest import STUCK, cli_main, ctrl_c_when_stuck, harness_cmd
from harness import lock, store

pytest.importorskip("ray")
pytestmark = pytest.mark.slow

RUN = ["run", "--suite", "smoke", "--agents", "sac", "--tasks", "cartpole-swingup", "--seeds", "2",
       "--steps", "1000", "--set", "eval_every=200", "--set", "episode_steps=100", "--set", "init_steps=100",
       "--set", "hidden=32", "--set", "batch_size=32", "--set", "precision=fp32"]


@dataclass
class Head:
    address: str
    env: dict  # what a driver needs to join it
    pid: int  # the `ray start --block` process; every Ray process of the head is in its session


def session_pids(sid: int) -> list[int]:
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if os.getsid(int(entry.name)) == sid:
                    pids.append(int(entry.name))
            except OSError:
                pass
    return pids


def task_pids(sid: int, title: str) -> list[int]:
    """The Ray workers in session `sid` running a task: Ray titles them "ray::<task name>"."""
    pids = []
    for pid in session_pids(sid):
        try:
            if Path(f"/proc/{pid}/cmdline").read_bytes().startswith(f"ray::{title}".encode()):
                pids.append(pid)
        except OSError:
            pass
    return pids


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def head():
    work = Path(tempfile.mkdtemp(prefix="ray-", dir="/tmp"))  # short: Ray's socket paths must fit 107 bytes
    (work / "token").write_text(uuid.uuid4().hex)
    # An outside agent's module, where the driver and the head's workers both import it from.
    (work / "code").mkdir()
    (work / "code" / "stuck.py").write_text(STUCK)
    path = os.pathsep.join(p for p in (str(work / "code"), os.environ.get("PYTHONPATH")) if p)
    env = dict(os.environ, RAY_AUTH_MODE="token", RAY_AUTH_TOKEN_PATH=str(work / "token"), PYTHONPATH=path)
    env.pop("RAY_ADDRESS", None)
    port = free_port()
    log = work / "head.log"
    proc = subprocess.Popen(
        [sys.executable, "-m", "ray.scripts.scripts", "start", "--head", "--block", f"--port={port}",
         "--num-cpus=2", "--num-gpus=0", "--object-store-memory=100000000", "--include-dashboard=false",
         "--disable-usage-stats", f"--temp-dir={work / 'ray'}"],
        env=env, stdout=open(log, "w"), stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.time() + 120
        while "Ray runtime started" not in log.read_text():
            assert proc.poll() is None and time.time() < deadline, log.read_text()
            time.sleep(0.2)
        yield Head(f"127.0.0.1:{port}", env, proc.pid)
    finally:
        for pid in session_pids(proc.pid):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        proc.wait()
        shutil.rmtree(work, ignore_errors=True)


def harness(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(harness_cmd(*args), capture_output=True, text=True, env=env, timeout=300)


def runs(out: Path) -> list[Path]:
    return [store.run_dir(out, "smoke", "sac", "cartpole-swingup", s) for s in (0, 1)]


def evals(out: Path) -> list[pd.DataFrame]:
    return [pd.read_parquet(r / "evals.parquet").drop(columns="wall_time_s") for r in runs(out)]


def start(out: Path, head: Head) -> subprocess.Popen:
    return subprocess.Popen(harness_cmd(*RUN, "--out", str(out), "--executor", "ray", "--address", head.address),
                            env=head.env, stdout=open(out.parent / f"{out.name}.txt", "w"),
                            stderr=subprocess.STDOUT, start_new_session=True)


def wait_for_checkpoint(out: Path, proc: subprocess.Popen) -> None:
    """Until the group has checkpointed once (at its evaluation at step 200) and trains on."""
    checkpoints = out / "smoke" / "checkpoints"
    deadline = time.time() + 300
    while time.time() < deadline:
        status = store.read_json(runs(out)[0] / "status.json") or {}
        if checkpoints.is_dir() and any(checkpoints.iterdir()) and status.get("step", 0) >= 200:
            return
        assert proc.poll() is None, (out.parent / f"{out.name}.txt").read_text()
        time.sleep(0.05)
    raise AssertionError("no checkpoint appeared")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The local executor's results for RUN."""
    out = tmp_path_factory.mktemp("local")
    with pytest.MonkeyPatch.context() as mp:
        assert cli_main(mp, *RUN, "--workers", "1", "--out", str(out)) == 0
    return evals(out)


def test_ray_gives_exactly_the_local_results(head, reference, tmp_path):
    result = harness(*RUN, "--out", str(tmp_path), "--executor", "ray", "--address", head.address, env=head.env)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "eval at 1000" in result.stdout and "1 node(s) fit a group" in result.stdout
    for got, want in zip(evals(tmp_path), reference):
        pd.testing.assert_frame_equal(got, want, check_exact=True)
    for run in runs(tmp_path):
        assert json.loads((run / "status.json").read_text())["state"] == "done"
        assert not (run / lock.NAME).exists()
    assert not list((tmp_path / "smoke").glob(".ray-probe-*"))


def test_a_killed_worker_is_retried_and_resumes_from_its_checkpoint(head, reference, tmp_path):
    out = tmp_path / "out"
    proc = start(out, head)
    try:
        wait_for_checkpoint(out, proc)
        workers = task_pids(head.pid, "harness sac/cartpole-swingup")
        assert len(workers) == 1
        os.kill(workers[0], signal.SIGKILL)  # like a node's out-of-memory killer
        assert proc.wait(timeout=300) == 0, (tmp_path / "out.txt").read_text()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    log = store.log_path(out, "smoke", "sac", "cartpole-swingup").read_text()
    resumed = [int(n) for n in re.findall(r"resumed at step (\d+)", log)]
    assert len(resumed) == 1 and resumed[0] >= 200, log
    for got, want in zip(evals(out), reference):
        pd.testing.assert_frame_equal(got, want, check_exact=True)


def test_ctrl_c_stops_at_a_checkpoint_and_the_same_command_resumes(head, reference, tmp_path):
    out = tmp_path / "out"
    proc = start(out, head)
    wait_for_checkpoint(out, proc)
    os.killpg(proc.pid, signal.SIGINT)
    assert proc.wait(timeout=120) == 130, (tmp_path / "out.txt").read_text()
    for run in runs(out):
        status = json.loads((run / "status.json").read_text())
        assert status["state"] == "pending" and "interrupted at step" in status["reason"]
        assert not (run / lock.NAME).exists()
    result = harness(*RUN, "--out", str(out), "--executor", "ray", "--address", head.address, env=head.env)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "resumed at step" in result.stdout and "resumed at step 0" not in result.stdout
    for got, want in zip(evals(out), reference):
        pd.testing.assert_frame_equal(got, want, check_exact=True)


def test_the_first_ctrl_c_stops_a_group_whose_update_never_returns(head, tmp_path):
    out = tmp_path / "out"
    args = [a if a != "sac" else "stuck:Stuck" for a in RUN]
    run = store.run_dir(out, "smoke", "stuck.Stuck", "cartpole-swingup", 0)
    code, output = ctrl_c_when_stuck([*args, "--out", str(out), "--executor", "ray", "--address", head.address], run,
                                     env=head.env)
    assert code == 130, output
    assert "Traceback" not in output and "abandoned" in output, output
    for seed in (0, 1):
        status = store.read_json(store.run_dir(out, "smoke", "stuck.Stuck", "cartpole-swingup", seed) / "status.json")
        assert (status["state"], status["step"]) == ("pending", 200), status
    assert not (run / lock.NAME).exists()
    assert store.group_checkpoints(out, "smoke", "stuck.Stuck", "cartpole-swingup")


def test_a_results_path_the_workers_do_not_share_is_refused(head, tmp_path):
    """The driver runs in a mount namespace of its own with a tmpfs over --out: what it writes
    there the Ray workers, outside that namespace, never see, as on a node-local disk."""
    if subprocess.run(["unshare", "--mount", "true"], capture_output=True).returncode != 0:
        pytest.skip("needs `unshare --mount` (root)")
    private = tmp_path / "private"
    private.mkdir()
    cmd = harness_cmd(*RUN, "--out", str(private), "--executor", "ray", "--address", head.address)
    result = subprocess.run(["unshare", "--mount", "sh", "-c", f"mount -t tmpfs tmpfs {private} && exec \"$@\"",
                             "sh", *cmd], capture_output=True, text=True, env=head.env, timeout=120)
    assert result.returncode == 2, result.stdout + result.stderr
    assert f"Ray workers cannot write to the results path {private}/smoke" in result.stderr
    assert "filesystem that all nodes share" in result.stderr
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not any(private.iterdir())  # no probe file left on the workers' side


def test_a_group_no_node_can_hold_is_refused(head, tmp_path):
    result = harness(*RUN, "--out", str(tmp_path), "--executor", "ray", "--address", head.address,
                     "--ray-cpus", "4", env=head.env)
    assert result.returncode == 2
    assert "no node of the Ray cluster has 4 CPUs" in result.stderr and "2 CPUs" in result.stderr


@pytest.mark.parametrize("args, message", [
    (["--executor", "dask"], "--executor must be local or ray, got 'dask'"),
    (["--executor", "ray", "--address", "head-node"], "--address takes 'auto' or HOST:PORT"),
    (["--executor", "ray", "--address", f"127.0.0.1:{free_port()}"], "cannot reach the Ray cluster"),
    (["--executor", "ray", "--device", "cuda"], "needs --ray-gpus"),
])
def test_ray_mistakes_are_one_line_and_exit_2(tmp_path, args, message):
    result = harness(*RUN, *args, "--out", str(tmp_path))
    assert result.returncode == 2, result.stderr
    assert message in result.stderr
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not any(tmp_path.iterdir())


def test_without_ray_installed_the_error_says_how_to_install_it(tmp_path):
    hide_ray = "import sys; sys.modules['ray'] = None; from harness.cli import main; main()"
    result = subprocess.run([sys.executable, "-c", hide_ray, *RUN, "--executor", "ray", "--out", str(tmp_path)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert result.stderr.strip() == "harness: error: ray is not installed: pip install -e '.[ray]'"
