"""`harness verify`: train the first steps of committed runs again, with the code of the commit
that trained them, and compare the evaluations bit for bit.

The installed harness is never what re-trains: a run's commit is taken out of this repository
(`git archive`) into a temporary folder, and that tree's own `harness run` trains in a subprocess
with the tree alone on PYTHONPATH, every key of the run's recorded configuration given with
`--set`, into a temporary results folder. Runs of commits before `GROUP_INDEPENDENT_SINCE` are
trained in their recorded group (`group_seeds`), since on those commits a seed's last bits depend
on its group (docs/protocol.md, Random streams).

Floating point is reproducible only on the same arithmetic: where the CPU model, torch threads or
a library version differ from what the run recorded, a difference is reported as one between
machines, not a failure.
"""

import fnmatch
import hashlib
import io
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import tarfile
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd
import pyarrow as pa

from harness import store
from harness.config import config_hash
from harness.errors import UserError

# 02908e5 moved the agents from fused Adam to for-each Adam; from it on, a seed's numbers are the
# same alone and in any group (docs/protocol.md).
GROUP_INDEPENDENT_SINCE = "02908e5c0f486ad3ea24647f18708be33b9f0b3a"
ROW_KEYS = ("agent", "task", "seed", "step", "episode")
TIMING = ("wall_time_s", "steps_per_s")
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
COMMIT = re.compile(r"[0-9a-f]{7,40}")


@dataclass
class Run:
    """A committed run to verify, and how far."""
    path: Path
    agent: str
    task: str
    seed: int
    meta: dict
    commit: str
    steps: int

    @property
    def name(self) -> str:
        return f"{self.agent}/{self.task}/{self.seed}"


@dataclass
class Job:
    """One re-training: seeds of one agent and task, with one configuration, at one commit."""
    commit: str
    agent: str  # the agent the run was built as (a variant's base)
    task: str
    config: dict
    device: str
    seeds: list[int]
    runs: list[Run] = field(default_factory=list)


@dataclass
class Outcome:
    """What verifying one run found: `result` is identical, FAIL, or differs (other machine)."""
    run: str
    commit: str
    trained: str            # the seeds trained together to reproduce it
    steps: int
    machine: str            # "same", or how this machine differs from the run's
    result: str
    reason: str = ""
    step: int | None = None          # the first differing evaluation row
    episode: int | None = None
    column: str | None = None
    committed: float | None = None
    retrained: float | None = None
    abs_diff: float | None = None
    rel_diff: float | None = None
    rows_differing: int | None = None
    rows: int | None = None
    max_abs_return_diff: float | None = None
    train_first_step: int | None = None  # the first training episode whose row differs


def repository() -> Path:
    """The git repository the harness package lies in: the commits verify can run."""
    here = Path(__file__).resolve().parent
    found = git(here, "rev-parse", "--show-toplevel")
    if found.returncode:
        raise UserError(f"the harness at {here} is not in a git checkout; verify runs the commit each run records, "
                        "from the repository: install the harness from a clone")
    return Path(found.stdout.strip())


def git(repo: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True)


def group_independent(repo: Path, commit: str) -> bool:
    """Whether `commit` computes a seed alike in any group (it descends from GROUP_INDEPENDENT_SINCE)."""
    return git(repo, "merge-base", "--is-ancestor", GROUP_INDEPENDENT_SINCE, commit).returncode == 0


def agents_sha256(root: Path) -> str:
    """The hash of the agents' source under `root`: every agents/**/*.py file in path order, each
    as its path relative to `root`, a NUL, its bytes and a NUL."""
    digest = hashlib.sha256()
    for path in sorted((Path(root) / "agents").rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def first_commit(meta: dict) -> str | None:
    """The commit that trained the run's first steps: its start at step 0's, else the run's own."""
    first = next((s for s in meta.get("starts", []) if s.get("step") == 0), None)
    return first.get("git_commit") if first else meta.get("git_commit")


def select(folder: Path, patterns: list[str] | None) -> list[tuple[Path, dict]]:
    """The runs under `folder` that `patterns` (AGENT/TASK/SEED, shell wildcards) name, all where
    None, with their config.json; a UserError where none is left or a pattern names none."""
    runs = store.run_dirs(folder)
    metas = [(run, store.read_config(run)) for run in runs]
    if all(meta is None for _, meta in metas):
        raise UserError(f"no run under {folder} has a config.json; verify re-trains runs from their config")
    names = {run: "/".join(map(str, store.run_id(run))) for run in runs}
    chosen = metas
    if patterns is not None:
        for pattern in patterns:
            if not any(fnmatch.fnmatchcase(names[run], pattern) for run, _ in metas):
                raise UserError(f"--runs {pattern!r} names no run under {folder} (give AGENT/TASK/SEED, e.g. "
                                f"{names[runs[0]]}; wildcards allowed)")
        chosen = [(run, meta) for run, meta in metas if any(fnmatch.fnmatchcase(names[run], p) for p in patterns)]
    out = []
    for run, meta in chosen:
        if meta is None:
            raise UserError(f"{run} has no config.json; verify re-trains a run from its config")
        out.append((run, meta))
    return out


def prepare(repo: Path, folder: Path, patterns: list[str] | None, steps: int) -> list[Run]:
    """Every selected run with the commit to re-train it at and its step count, after checking
    everything a user could have got wrong: the whole check fails before any training starts."""
    if steps <= 0:
        raise UserError(f"--steps must be positive, got {steps}")
    runs = []
    for path, meta in select(folder, patterns):
        agent, task, seed = store.run_id(path)
        if (meta.get("agent"), meta.get("task"), meta.get("seed")) != (agent, task, seed):
            raise UserError(f"{path}/config.json is the config of {meta.get('agent')}/{meta.get('task')}/"
                            f"{meta.get('seed')}, not of the run whose folder holds it")
        commit = first_commit(meta)
        if not isinstance(commit, str) or not COMMIT.fullmatch(commit):
            raise UserError(f"{path}: its commit {str(commit)[:60]!r} is not a commit id (a '+dirty' one trained "
                            "with changes that were never committed)")
        if git(repo, "cat-file", "-e", f"{commit}^{{commit}}").returncode:
            raise UserError(f"{path}: commit {commit} is not in this repository ({repo}); fetch it, or verify "
                            "where it is")
        base = meta.get("base_agent") or agent
        if not NAME.fullmatch(base):
            raise UserError(f"{path}: agent {base!r} is not one of the repository's; verify re-trains built-in agents")
        cfg = meta["config"]
        total, every = cfg.get("steps"), cfg.get("eval_every")
        if not all(isinstance(v, int) and v > 0 for v in (total, every)):
            raise UserError(f"{path}/config.json: steps and eval_every must be positive integers")
        # A run trained to n evaluates at n: below its steps, stop at one of its own evaluations.
        n = total if steps >= total else steps // every * every
        if n == 0:
            raise UserError(f"--steps {steps} reaches no evaluation of {agent}/{task}/{seed} after step 0 "
                            f"(it evaluates every {every:,} steps)")
        group = meta.get("group_seeds") or [seed]
        if seed not in group or not all(isinstance(s, int) and s >= 0 for s in group):
            raise UserError(f"{path}/config.json: group_seeds {group!r} must be seeds and hold its own, {seed}"[:300])
        runs.append(Run(path, agent, task, seed, meta, commit, n))
    return runs


def plan(repo: Path, runs: list[Run]) -> list[Job]:
    """The re-trainings that reproduce `runs`. On a group-independent commit the runs of one
    configuration train as one group of the selected seeds; before, each its recorded group."""
    jobs: dict[str, Job] = {}
    independent = {c: group_independent(repo, c) for c in {r.commit for r in runs}}
    for run in runs:
        group = [run.seed] if independent[run.commit] else list(run.meta.get("group_seeds") or [run.seed])
        cfg = {**run.meta["config"], "steps": run.steps}
        base = run.meta.get("base_agent") or run.agent
        device = run.meta.get("device") or "cpu"
        key = json.dumps([run.commit, base, run.task, cfg, device, None if independent[run.commit] else group])
        job = jobs.setdefault(key, Job(run.commit, base, run.task, cfg, device, []))
        job.seeds = sorted(set(job.seeds) | set(group))
        job.runs.append(run)
    return list(jobs.values())


def machine_difference(meta: dict, steps: int) -> str | None:
    """How this machine differs from the one that trained the run's first `steps` steps, or None:
    its CPU model, its torch threads (the local executor's 1), its recorded library versions."""
    if (meta.get("device") or "cpu") != "cpu":
        return f"trained on {meta['device']}, whose model is not recorded"
    starts = [s for s in meta.get("starts", []) if isinstance(s.get("step"), int) and s["step"] < steps]
    if not any(s["step"] == 0 for s in starts):
        return "the machine of its first steps is not recorded"
    here = store.machine()["cpu"]
    cpus = {s["machine"].get("cpu") if isinstance(s.get("machine"), dict) else None for s in starts}
    reasons = sorted(f"CPU {cpu} (here {here})" for cpu in cpus if cpu != here)
    reasons += sorted({f"{s['torch_threads']} torch threads (here 1)" for s in starts if s.get("torch_threads", 1) != 1})
    recorded, now = meta.get("versions"), store.versions()
    if not isinstance(recorded, dict):
        return "; ".join([*reasons, "its library versions are not recorded"])
    reasons += [f"{pkg} {v} (here {now.get(pkg)})" for pkg, v in sorted(recorded.items()) if now.get(pkg, v) != v]
    return "; ".join(reasons) or None


class Unreadable(Exception):
    """A results file that is missing, not parquet, or without the columns rows are paired by."""


def read_rows(path: Path, steps: int, needed: tuple[str, ...] = ("step", "episode")) -> pd.DataFrame:
    """A parquet file's rows at steps up to `steps`, in (step, episode) order."""
    try:
        frame = pd.read_parquet(path)
    except (OSError, pa.ArrowException) as e:
        raise Unreadable(f"{path}: unreadable ({str(e).splitlines()[0] if str(e) else type(e).__name__})"[:300]) from None
    if missing := [c for c in needed if c not in frame.columns]:
        raise Unreadable(f"{path}: no column {', '.join(missing)}")
    return frame[frame["step"] <= steps].sort_values(["step", "episode"]).reset_index(drop=True)


def value_columns(frame: pd.DataFrame) -> list[str]:
    return [c for c in frame.columns if c not in ROW_KEYS and c not in TIMING]


def bits(values: pd.Series) -> np.ndarray:
    """Values as comparable raw bits: 0.0 and -0.0 differ, a NaN equals the same NaN."""
    return np.ascontiguousarray(values.to_numpy(dtype=np.float64)).view(np.int64)


class Unpaired(NamedTuple):
    """The first row that one side has and the other lacks."""
    step: int
    episode: int
    why: str


def differing(committed: pd.DataFrame, retrained: pd.DataFrame) -> tuple[np.ndarray, list[str]] | Unpaired:
    """Which rows differ (a mask) and in which columns; or, where the rows do not pair up (a row
    or a column missing on one side), the first unpaired row's step and episode and what is missing."""
    keys = ["step", "episode"]
    ours, theirs = committed[keys].to_numpy(), retrained[keys].to_numpy()
    if ours.shape != theirs.shape or (ours != theirs).any():
        mine, other = {tuple(map(int, r)) for r in ours}, {tuple(map(int, r)) for r in theirs}
        step, episode = min(mine ^ other)
        side = "committed file" if (step, episode) in other else "re-trained run"
        return Unpaired(step, episode, f"the {side} has no row at step {step}, episode {episode}")
    columns = value_columns(committed)
    if absent := [c for c in columns if c not in retrained.columns]:
        return Unpaired(int(committed["step"].min()), 0, f"the re-trained run has no column {', '.join(absent)}")
    mask = np.zeros(len(committed), dtype=bool)
    for c in columns:
        mask |= bits(committed[c]) != bits(retrained[c])
    return mask, columns


def compare(committed: pd.DataFrame, retrained: pd.DataFrame, outcome: Outcome) -> bool:
    """Fill `outcome` with the first difference between two evaluation tables; True where identical."""
    found = differing(committed, retrained)
    if isinstance(found, Unpaired):
        outcome.step, outcome.episode, outcome.reason = found
        return False
    mask, columns = found
    outcome.rows, outcome.rows_differing = len(committed), int(mask.sum())
    outcome.max_abs_return_diff = float((committed["return"] - retrained["return"]).abs().max()) if len(mask) else 0.0
    if not mask.any():
        return True
    i = int(np.flatnonzero(mask)[0])
    column = next(c for c in columns if bits(committed[c].iloc[[i]])[0] != bits(retrained[c].iloc[[i]])[0])
    a, b = float(committed[column].iloc[i]), float(retrained[column].iloc[i])
    outcome.step, outcome.episode, outcome.column = int(committed["step"].iloc[i]), int(committed["episode"].iloc[i]), column
    outcome.committed, outcome.retrained, outcome.abs_diff = a, b, abs(a - b)
    outcome.rel_diff = abs(a - b) / abs(a) if a else None
    return False


def first_train_difference(committed: pd.DataFrame, retrained: pd.DataFrame) -> int | None:
    """The step of the first training episode whose row differs (or is missing), None where none does."""
    found = differing(committed, retrained)
    if isinstance(found, Unpaired):
        return found.step
    mask, _ = found
    return int(committed["step"][mask].iloc[0]) if mask.any() else None


@contextmanager
def workspace() -> Iterator[Path]:
    """A temporary folder for the commits' trees and the re-trained runs, removed afterwards, also
    after Ctrl-C or SIGTERM. Both are turned into KeyboardInterrupt meanwhile, SIGINT too because a
    shell starts a background job (`harness verify ... &`) with SIGINT ignored, as `harness run` takes it."""
    def interrupt(signum, frame):
        raise KeyboardInterrupt

    previous = {sig: signal.signal(sig, interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    root = Path(tempfile.mkdtemp(prefix="harness-verify-"))
    try:
        yield root
    finally:
        shutil.rmtree(root, ignore_errors=True)
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def extract(repo: Path, commit: str, dest: Path) -> Path:
    """The tree of `commit` but its reports, written to `dest` (not a checkout: the repository is
    left as it is, and nothing of it needs cleaning up)."""
    # The committed reports are most of a tree and no part of its code.
    archive = subprocess.run(["git", "-C", str(repo), "archive", "--format=tar", commit, "--", ":(exclude)reports"],
                             capture_output=True, check=True)
    with tarfile.open(fileobj=io.BytesIO(archive.stdout)) as tar:
        tar.extractall(dest, filter="data")
    return dest


def train(tree: Path, job: Job, out: Path) -> str | None:
    """Train `job` with the tree's own `harness run` into `out`; None, or why it failed. The run
    is a process group of its own, killed whole if this one is interrupted."""
    suite = out / "verify.toml"
    suite.parent.mkdir(parents=True, exist_ok=True)
    suite.write_text(f"agents = [{json.dumps(job.agent)}]\ntasks = [{json.dumps(job.task)}]\n")
    sets = [arg for key, value in job.config.items() if key != "steps" for arg in ("--set", f"{key}={json.dumps(value)}")]
    cmd = [sys.executable, "-c", "from harness.cli import main; main()", "run", "--suite", str(suite),
           "--agents", job.agent, "--tasks", job.task, "--seed-list", ",".join(map(str, job.seeds)),
           "--steps", str(job.config["steps"]), "--out", str(out), "--workers", "1", "--device", job.device, *sets]
    log = out / "run.log"
    with open(log, "w") as f:
        process = subprocess.Popen(cmd, cwd=tree, env={**os.environ, "PYTHONPATH": str(tree)}, stdout=f,
                                   stderr=subprocess.STDOUT, start_new_session=True)
        try:
            code = process.wait()
        except BaseException:
            with suppress(ProcessLookupError):
                os.killpg(process.pid, signal.SIGKILL)
            process.wait()
            raise
    if code == 0:
        return None
    lines = [line for line in log.read_text(errors="replace").splitlines() if line.strip()]
    said = next((line for line in reversed(lines) if line.startswith("harness: error:")), lines[-1] if lines else "")
    return f"harness run at {job.commit[:12]} exited {code}: {said.strip()}"[:300]


def check(run: Run, job: Job, out: Path, error: str | None) -> Outcome:
    """Compare one committed run with its re-trained twin under `out`."""
    difference = machine_difference(run.meta, run.steps)
    outcome = Outcome(run.name, run.commit, ",".join(map(str, job.seeds)), run.steps,
                      difference or "same", "FAIL")
    if error:
        outcome.reason = error
        return outcome
    twin = store.run_in(out / "verify", job.agent, job.task, run.seed)
    made = store.read_config(twin) or {}
    if made.get("config") != job.config:
        changed = sorted(k for k in {*job.config, *made.get("config", {})}
                         if job.config.get(k) != made.get("config", {}).get(k))
        outcome.reason = f"the commit resolves another config from config.json's: {', '.join(changed)}"
        return outcome
    try:
        evals = [read_rows(path / "evals.parquet", run.steps, ("step", "episode", "return")) for path in (run.path, twin)]
        same = compare(*evals, outcome)
        if (run.path / "train.parquet").is_file():
            outcome.train_first_step = first_train_difference(*[read_rows(path / "train.parquet", run.steps)
                                                                for path in (run.path, twin)])
            same = same and outcome.train_first_step is None
    except (Unreadable, ValueError) as e:  # ValueError: a column that is not numbers
        outcome.reason = str(e)[:300]
        return outcome
    if same:
        outcome.result = "identical"
    elif difference and not outcome.reason:
        outcome.result = "differs (other machine)"
    return outcome


def refused(run: Run, tree: Path) -> str | None:
    """Why the run is refused before training: its config does not hash to its config_hash, or its
    recorded agent source is not its commit's."""
    if config_hash(run.meta["config"]) != run.meta.get("config_hash"):
        return "config.json's config does not hash to its config_hash: it was changed after training"
    recorded = run.meta.get("agent_source_sha256")
    if recorded is not None and recorded != agents_sha256(tree):
        return f"agents/ at {run.commit[:12]} hashes {agents_sha256(tree)[:12]}, config.json records {str(recorded)[:12]}"
    return None


def verify(folder: Path, steps: int, patterns: list[str] | None, say: Callable[[str], None]) -> list[Outcome]:
    """Re-train and compare every selected run of `folder`; `say` hears what is being trained."""
    repo = repository()
    runs = prepare(repo, folder, patterns, steps)
    outcomes: dict[str, Outcome] = {}
    with workspace() as root:
        trees = {c: extract(repo, c, root / f"tree-{c}") for c in sorted({run.commit for run in runs})}
        for run in runs:
            if reason := refused(run, trees[run.commit]):
                outcomes[run.name] = Outcome(run.name, run.commit, "-", run.steps,
                                             machine_difference(run.meta, run.steps) or "same", "FAIL", reason)
        jobs = plan(repo, [run for run in runs if run.name not in outcomes])
        for k, job in enumerate(jobs, 1):
            say(f"[{k}/{len(jobs)}] training {job.agent} on {job.task}, seeds {','.join(map(str, job.seeds))}, "
                f"to step {job.config['steps']:,} at {job.commit[:12]}")
            out = root / f"results-{k}"
            began = time.monotonic()
            error = train(trees[job.commit], job, out)
            say(f"      {(time.monotonic() - began) / 60:.1f} min")
            for run in job.runs:
                outcomes[run.name] = check(run, job, out, error)
    return [outcomes[run.name] for run in runs]


def write(path: Path, outcomes: list[Outcome]) -> None:
    """The outcomes as CSV or JSON, by the file's suffix."""
    rows = [asdict(o) for o in outcomes]
    if path.suffix == ".json":
        clean = [{k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in r.items()} for r in rows]
        store.write_json(path, {"runs": clean})
    else:
        store.atomic_write(path, lambda tmp: pd.DataFrame(rows, columns=list(Outcome.__dataclass_fields__)).to_csv(tmp, index=False))
