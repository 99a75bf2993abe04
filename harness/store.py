"""How runs are stored: the folder layout, the parquet schemas, and atomic writes.

    <root>/<suite>/runs/agent=<a>/task=<t>/seed=<s>/
        config.json  evals.parquet  train.parquet  status.json  checkpoint/  rollouts/
    <root>/<suite>/logs/<agent>_<task>.log

Every file is written to a temporary file in the same folder and moved into place with
os.replace, so a reader (or a crash) sees the old file or the new one, never half of one.
"""

import glob
import json
import os
import platform
import shutil
import subprocess
import tempfile
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from harness.errors import UserError

KEYS = [("agent", pa.string()), ("task", pa.string()), ("seed", pa.int64())]
EVAL_SCHEMA = pa.schema(KEYS + [
    ("step", pa.int64()),
    ("episode", pa.int64()),
    ("return", pa.float64()),
    ("discounted_return", pa.float64()),  # sum_t gamma^t r_t from the first state
    ("q_initial", pa.float64()),          # the critic's estimate of that, at the first state
    ("wall_time_s", pa.float64()),
])
TRAIN_SCHEMA = pa.schema(KEYS + [
    ("step", pa.int64()),
    ("episode", pa.int64()),
    ("return", pa.float64()),
    ("length", pa.int64()),
    ("critic_loss", pa.float64()),
    ("actor_loss", pa.float64()),
    ("alpha", pa.float64()),
    ("entropy", pa.float64()),
    ("q", pa.float64()),
    ("steps_per_s", pa.float64()),
    ("wall_time_s", pa.float64()),
])
_UMASK = os.umask(0)
os.umask(_UMASK)
PACKAGES = ("torch", "dm-control", "mujoco", "numpy", "pandas", "pyarrow", "rerun-sdk")


def run_dir(root: Path, suite: str, agent: str, task: str, seed: int) -> Path:
    return Path(root) / suite / "runs" / f"agent={agent}" / f"task={task}" / f"seed={seed}"


def log_path(root: Path, suite: str, agent: str, task: str) -> Path:
    return Path(root) / suite / "logs" / f"{agent}_{task}.log"


def atomic_write(path: Path, write: Callable[[str], None]) -> None:
    """Call `write(tmp_path)`, fsync, then move the file onto `path`; on failure `path` is untouched."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes files 0600; results are meant to be shared
    try:
        write(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path: Path, data: dict) -> None:
    def write(tmp: str) -> None:
        Path(tmp).write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    atomic_write(path, write)


def read_json(path: Path) -> dict | None:
    try:
        return json.loads(Path(path).read_text())
    except (FileNotFoundError, NotADirectoryError, json.JSONDecodeError):
        return None


def write_rows(path: Path, rows: list[dict], schema: pa.Schema) -> None:
    """Write rows as a parquet file of exactly `schema` (a column a row lacks is null)."""
    table = pa.Table.from_pylist([{f.name: r.get(f.name) for f in schema} for r in rows], schema=schema)
    atomic_write(path, lambda tmp: pq.write_table(table, tmp))


def versions() -> dict:
    out = {}
    for pkg in PACKAGES:
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def machine() -> dict:
    """Where a run (or a resumed stretch of it) trained: host, CPU model and cores."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    return {"host": platform.node(), "cpu": cpu, "cores": os.cpu_count()}


def git_commit() -> str | None:
    """The harness's own commit (with '+dirty' for uncommitted changes), or None outside git."""
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return commit + ("+dirty" if dirty else "")


def run_dirs(root: Path) -> list[Path]:
    """Every run folder under a suite's results folder; a UserError where there are none."""
    runs = sorted((Path(root) / "runs").glob("agent=*/task=*/seed=*"))
    if not runs:
        raise UserError(f"no runs under {root} (expected {root}/runs/agent=*/task=*/seed=*)")
    return runs


RESULT_FILES = ("config.json", "status.json", "evals.parquet", "train.parquet")


def export_done(root: Path, dest: Path) -> tuple[list[Path], list[Path]]:
    """Copy each done run's RESULT_FILES to the same place under `dest`, leaving checkpoints,
    policies and recordings behind: what a results commit needs. Returns (copied, not done) runs."""
    copied, left = [], []
    for run in run_dirs(root):
        if (read_json(run / "status.json") or {}).get("state") != "done":
            left.append(run)
            continue
        target = Path(dest) / run.relative_to(root)
        target.mkdir(parents=True, exist_ok=True)
        for name in RESULT_FILES:
            shutil.copy2(run / name, target / name)
        copied.append(target)
    return copied, left


def load(root: Path, kind: str = "evals") -> pd.DataFrame:
    """Every run's `evals` (or `train`) rows under a suite folder, as one DataFrame."""
    files = sorted(glob.glob(str(Path(root) / "runs" / "agent=*" / "task=*" / "seed=*" / f"{kind}.parquet")))
    if not files:
        return pd.DataFrame(columns=(EVAL_SCHEMA if kind == "evals" else TRAIN_SCHEMA).names)
    return pd.concat([pd.read_parquet(f) for f in files], ignore_index=True)
