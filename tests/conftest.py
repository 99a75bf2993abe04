import io
import os
import signal
import subprocess
import sys
import time
import warnings
from contextlib import redirect_stdout
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent
# A tiny slice of the smoke suite: sac and td3 on cartpole-swingup, seeds 0 and 1, 100-step episodes,
# 400 steps, evaluated at 0, 200 and 400 (the last evaluation saves a policy and a recording).
TINY_RUN = ["--suite", "smoke", "--agents", "sac,td3", "--tasks", "cartpole-swingup", "--steps", "400",
            "--set", "eval_every=200", "--set", "init_steps=100", "--set", "episode_steps=100", "--workers", "2"]


def harness_cmd(*args: str) -> list[str]:
    """The `harness` console script, run in this interpreter (works without the venv on PATH)."""
    return [sys.executable, "-c", "from harness.cli import main; main()", *args]


def cli_main(monkeypatch, *args: str) -> int:
    """`harness ARGS` in this process (fast: no torch import per call); returns its exit code.

    The tests' one way to call the command line; a test starts `harness_cmd` as a subprocess only
    where a process of its own is the point (signals, resource limits, MUJOCO_GL read at import).
    What `main` changes for the process (its warning format, the finder of modules in the working
    directory on sys.meta_path) is put back when `monkeypatch` undoes.
    """
    from harness import cli

    monkeypatch.setattr(sys, "argv", ["harness", *args])
    monkeypatch.setattr(sys, "meta_path", list(sys.meta_path))
    monkeypatch.setattr(warnings, "showwarning", warnings.showwarning)
    with pytest.raises(SystemExit) as exit_:
        cli.main()
    return exit_.value.code


@pytest.fixture(autouse=True)
def one_thread():
    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory) -> tuple[Path, str]:
    """TINY_RUN trained once by `harness run`, for the tests of the command line and of recordings:
    its results root and what it printed. Tests read it, or copy it before changing anything."""
    out, printed = tmp_path_factory.mktemp("tiny-run"), io.StringIO()
    with pytest.MonkeyPatch.context() as mp, redirect_stdout(printed):
        code = cli_main(mp, "run", *TINY_RUN, "--out", str(out))
    assert code == 0, printed.getvalue()
    return out, printed.getvalue()


# An outside agent whose weights stop being finite: its seeds must fail, the others carry on.
POISONED = '''import torch

from agents import sac


class Poisoned(sac.SAC):
    """SAC whose actor's weights turn NaN at its first update"""

    PARAMS = sac.PARAMS

    def update(self, batch):
        with torch.no_grad():
            self.actor.net[0].weight.fill_(float("nan"))
        return super().update(batch)
'''


# An outside agent whose `update` stops returning at its 150th call: the first Ctrl-C must still stop it.
STUCK = '''import threading

from agents import sac


class Stuck(sac.SAC):
    """SAC whose update stops returning at its 150th call"""

    PARAMS = sac.PARAMS
    calls = 0

    def update(self, batch):
        Stuck.calls += 1
        if Stuck.calls >= 150:
            threading.Event().wait()
        return super().update(batch)
'''


def ctrl_c_when_stuck(args: list[str], run: Path, **popen) -> tuple[int, str]:
    """Run `harness ARGS` (a STUCK agent, checkpointing at step 200) with a stop grace of 3 s instead
    of a minute, set in the driver, which decides when a group is stuck; once `run` has checkpointed
    and its update hangs, send one Ctrl-C. Returns the exit code and the output."""
    from harness import store

    command = [sys.executable, "-c", "import harness.scheduler as s; s.STOP_GRACE_S = 3.0; "
               "from harness.cli import main; main()", *args]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, **popen)
    try:
        deadline = time.time() + 300
        while (store.read_json(run / "status.json") or {}).get("step") != 200:
            assert proc.poll() is None and time.time() < deadline, proc.stdout.read() if proc.poll() else "slow"
            time.sleep(0.2)
        time.sleep(3)  # update 150 comes at step 250: stuck by now
        os.killpg(proc.pid, signal.SIGINT)
        output, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode, output
