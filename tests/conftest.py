import sys
import warnings
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent


def harness_cmd(*args: str) -> list[str]:
    """The `harness` console script, run in this interpreter (works without the venv on PATH)."""
    return [sys.executable, "-c", "from harness.cli import main; main()", *args]


def cli_main(monkeypatch, *args: str) -> int:
    """`harness ARGS` in this process (fast: no torch import per call); returns its exit code.

    The tests' one way to call the command line; a test starts `harness_cmd` as a subprocess only
    where a process of its own is the point (signals, resource limits, MUJOCO_GL read at import).
    What `main` changes for the process (its warning format, the working directory on sys.path) is
    put back when `monkeypatch` undoes.
    """
    from harness import cli

    monkeypatch.setattr(sys, "argv", ["harness", *args])
    monkeypatch.setattr(sys, "path", list(sys.path))
    monkeypatch.setattr(warnings, "showwarning", warnings.showwarning)
    with pytest.raises(SystemExit) as exit_:
        cli.main()
    return exit_.value.code


@pytest.fixture(autouse=True)
def one_thread():
    torch.set_num_threads(1)
