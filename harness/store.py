"""How runs are stored: the folder layout, the parquet schemas, and atomic writes.

    <root>/<suite>/runs/agent=<a>/task=<t>/seed=<s>/
        config.json  evals.parquet  train.parquet  values.parquet  status.json
        policy/step_<N>.pt  rollouts/step_<N>.rrd
        policy/step_<N>.safetensors   (in an export, in place of the .pt: harness/policyfile.py)
    <root>/<suite>/rollouts/compare_<t>_seed=<s>_step_<N or latest>.rrd
    <root>/<suite>/checkpoints/<agent>_<task>_seeds=<s,...>/
    <root>/<suite>/logs/<agent>_<task>.log

Every file but a log (appended to) is written to a temporary file in the same folder and moved
into place with os.replace, so a reader (or a crash) sees the old file or the new one, never
half of one. What writes many files at once (`export`, a report) writes them all into a folder
of their own first (`staged`), so that a failure part-way leaves the destination as it was.
"""

import contextlib
import json
import math
import os
import platform
import re
import shutil
import subprocess
import tempfile
import uuid
import warnings
from collections.abc import Callable, Iterator
from importlib import metadata
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from harness import untrusted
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
# Episodes of the policy a soft critic evaluates (SAC's stochastic one), to compare the critic with
# the return it is trained to predict; empty for agents whose critic's value is the plain return.
VALUE_SCHEMA = pa.schema(KEYS + [
    ("step", pa.int64()),
    ("episode", pa.int64()),
    ("q_initial", pa.float64()),      # the critic's Q(s0, a0) at the sampled first action
    ("soft_return", pa.float64()),    # sum_t gamma^t r_t - alpha sum_{t>=1} gamma^t log pi(a_t|s_t)
    ("return", pa.float64()),
    ("discounted_return", pa.float64()),
    ("alpha", pa.float64()),
    ("wall_time_s", pa.float64()),
])
# A training episode's row: the harness's own columns around the episode means of an agent's metrics
# (what its `update` returns, of the names its `train_metrics` declares).
TRAIN_HEAD = KEYS + [
    ("step", pa.int64()),
    ("episode", pa.int64()),
    ("return", pa.float64()),
    ("length", pa.int64()),
]
TRAIN_TAIL = [
    ("steps_per_s", pa.float64()),
    ("wall_time_s", pa.float64()),
]
# The metric columns of every train.parquet, empty where its agent logs no such metric, so that one
# schema (TRAIN_SCHEMA) reads the training rows of every run: the built-in agents' metrics, which
# the committed results' train.parquet files hold and reports read (alpha, entropy).
COMMON_METRICS = ("critic_loss", "actor_loss", "alpha", "entropy", "q")


def train_schema(metrics: tuple[str, ...], own: tuple[str, ...] = ()) -> pa.Schema:
    """train.parquet's columns for an agent that logs `metrics`: between the harness's own columns,
    COMMON_METRICS, then the agent's other declared metrics, then the `own` columns of the metrics it
    logs undeclared (`own_column`), each a float."""
    names = dict.fromkeys(COMMON_METRICS + metrics + own)
    return pa.schema(TRAIN_HEAD + [(name, pa.float64()) for name in names] + TRAIN_TAIL)


def own_column(agent: str, metric: str) -> str:
    """The train.parquet column of a metric an agent's `update` returns beyond its `train_metrics`:
    named after the agent, `<agent>/<metric>`, so that one agent's own metric never reads as
    another's of the same name, nor as a declared one."""
    return f"{agent}/{metric}"


TRAIN_SCHEMA = train_schema(())  # the columns every run's train.parquet has (`load` reads the rest beside them)
# `harness evaluate`: episodes of saved policies played again, after training.
POLICY_EVAL_SCHEMA = pa.schema(KEYS + [
    ("step", pa.int64()),                 # the step the policy was saved at
    ("episode", pa.int64()),
    ("return", pa.float64()),
    ("discounted_return", pa.float64()),
    ("q_initial", pa.float64()),          # null where the policy file holds no critic (an export's)
    ("scored_return", pa.float64()),      # the run's own evals.parquet return of this episode, where it played it
])
PACKAGES = ("torch", "dm-control", "mujoco", "gymnasium", "numpy", "pandas", "pyarrow", "rerun-sdk")


def run_dir(root: Path, suite: str, agent: str, task: str, seed: int) -> Path:
    return run_in(Path(root) / suite, agent, task, seed)


def run_in(directory: Path, agent: str, task: str, seed: int) -> Path:
    """The run folder of (agent, task, seed) under a suite's results folder; a UserError where its
    names are not a run folder's (`RUN_PARTS`), so that no command writes a run that the others
    cannot read back: planning asks here before anything is written."""
    run = Path(directory) / "runs" / f"agent={agent}" / f"task={task}" / f"seed={seed}"
    if run_id(run) is None:
        raise UserError(f"{agent}/{task}/seed={seed} cannot name a run folder: an agent's name (module.Class for "
                        "module:Class) must be ASCII letters, digits, '_', '.' or '-' and start with a letter or "
                        "digit, a task domain-task or gym:<id>, a seed a number")
    return run


# A run's own policy file (actor and critic, harness/checkpoint.py), then an export's (the actor only).
POLICY_SUFFIXES = (".pt", ".safetensors")


def policy_path(run: Path, step: int, suffix: str = ".pt") -> Path:
    return Path(run) / "policy" / f"step_{step}{suffix}"


POLICY_NAME = re.compile(r"step_(0|[1-9][0-9]*)(\.pt|\.safetensors)")


def policy_steps(run: Path) -> list[int]:
    """Steps at which `run` saved a policy, of either kind, ascending. What the harness does not
    write there (a `step_final.pt`, a folder) is no saved policy; anything else of a policy's name
    is one, for its reader to refuse where it is not a plain file (a FIFO)."""
    found = (POLICY_NAME.fullmatch(p.name) for p in (Path(run) / "policy").glob("step_*") if not p.is_dir())
    return sorted({int(m[1]) for m in found if m})


def policy_file(run: Path, step: int) -> Path | None:
    """The policy file `run` saved at `step`, its own before an export's, or None."""
    return next((path for suffix in POLICY_SUFFIXES if (path := policy_path(run, step, suffix)).exists()), None)


def rollout_path(run: Path, step: int) -> Path:
    """Where a recording of the run's policy at `step` goes: the final evaluation's, or `record`'s."""
    return Path(run) / "rollouts" / f"step_{step}.rrd"


def compare_rollout_path(directory: Path, task: str, seed: int, step: int | None) -> Path:
    """Where `record --compare` puts every agent's policy for (task, seed) at `step` (None: the latest)."""
    return Path(directory) / "rollouts" / f"compare_{task}_seed={seed}_step_{'latest' if step is None else step}.rrd"


def checkpoint_dir(root: Path, suite: str, agent: str, task: str, seeds: list[int]) -> Path:
    return Path(root) / suite / "checkpoints" / f"{agent}_{task}_seeds={','.join(map(str, seeds))}"


def group_checkpoints(root: Path, suite: str, agent: str, task: str) -> list[tuple[Path, list[int]]]:
    """Every checkpoint folder of (agent, task), with `.new` and `.prev` ones, and the seeds it holds."""
    found = []
    for path in sorted((Path(root) / suite / "checkpoints").glob(f"{agent}_{task}_seeds=*")):
        listed = path.name.removeprefix(f"{agent}_{task}_seeds=").removesuffix(".new").removesuffix(".prev")
        if re.fullmatch(r"\d+(,\d+)*", listed) and path.is_dir() and not path.is_symlink():
            found.append((path, [int(x) for x in listed.split(",")]))
    return found


def log_path(root: Path, suite: str, agent: str, task: str) -> Path:
    return Path(root) / suite / "logs" / f"{agent}_{task}.log"


def atomic_write(path: Path, write: Callable[[str], None]) -> None:
    """Call `write(tmp_path)`, fsync, then move the file onto `path`; on failure `path` is untouched."""
    path.parent.mkdir(parents=True, exist_ok=True)
    # Not mkstemp, which makes files 0600: results are meant to be shared, so the umask sets the mode.
    tmp = str(path.parent / f".{path.name}.{uuid.uuid4().hex[:12]}.tmp")
    os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))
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
    """A JSON object from a file, or None where the file is missing, unreadable, refused (see
    `untrusted`) or not an object."""
    try:
        data = untrusted.load_json(path)
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


# soft_critic, obs_dim and act_dim tell a report what it needs of the agent and the task without
# their code, agent_code what that code was (harness/agentcode.py); runs made before they were
# recorded lack them.
CONFIG_TYPES = {"suite": str, "agent": str, "base_agent": str, "overrides": dict, "task": str, "seed": int,
                "config": dict, "config_hash": str, "starts": list, "group_seeds": list, "protocol": dict,
                "soft_critic": bool, "obs_dim": int, "act_dim": int, "agent_code": dict,
                "git_commit": str, "device": str, "versions": dict}
AGENT_CODE_TYPES = {"class": str, "sources": dict, "package": dict}
START_TYPES = {"step": int, "time": str, "git_commit": str, "machine": dict, "torch_threads": int}
MACHINE_TYPES = {"host": str, "cpu": str, "cores": int}
PROTOCOL_TYPES = {"eval_episodes": int, "eval_every": int, "eval_action": str, "eval_policy": str,
                  "random_streams": str, "steps": str, "time_limit": str, "value_episodes": str}


def whole(value: object) -> bool:
    """Whether `value` is a whole number >= 0 (a step, a seed, a count), and not a bool."""
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def wrong_type(record: dict, types: dict[str, type], where: str = "") -> str | None:
    """The first of `types`' keys whose value in `record` is not of its type (int: `whole`), said in
    a few words; None (or no key) stands for unknown."""
    for key, kind in types.items():
        value = record.get(key)
        if value is None:
            continue
        if kind is int and not whole(value):
            return f"{where}{key} must be int >= 0, got {value!r}"
        if not isinstance(value, kind):
            return f"{where}{key} must be {kind.__name__}, got {value!r}"
    return None


def config_problem(meta: dict) -> str | None:
    """What in a config.json the harness does not write, or None: a top-level value of the wrong type,
    no `config`, a loop setting of the wrong type or out of its range, a start or protocol that is not
    a record of them. Reports and resumes read these; an agent's own settings are its code's to check."""
    from harness.config import LOOP_PARAMS, coerce  # brings torch: here, not for every command

    if "config" not in meta:
        return "no 'config'"
    problem = wrong_type(meta, CONFIG_TYPES)
    if problem is not None:
        return problem
    for key, param in LOOP_PARAMS.items():
        # The seeding scheme of another harness version is a true record of how its run was seeded.
        if key in meta["config"] and key != "seeding":
            try:
                coerce(key, meta["config"][key], param, f"config.{key}")
            except UserError as e:
                return str(e)
    if not all(isinstance(s, dict) for s in meta.get("starts", [])):
        return "starts must be a list of objects"
    for i, start in enumerate(meta.get("starts", [])):
        problem = wrong_type(start, START_TYPES, f"starts[{i}].") or wrong_type(start.get("machine") or {},
                                                                               MACHINE_TYPES, f"starts[{i}].machine.")
        if problem is not None:
            return problem
    if not all(whole(seed) for seed in meta.get("group_seeds", [])):
        return f"group_seeds must be whole numbers, got {meta['group_seeds']!r}"
    problem = wrong_type(meta.get("agent_code") or {}, AGENT_CODE_TYPES, "agent_code.")
    if problem is not None:
        return problem
    return wrong_type(meta.get("protocol", {}), PROTOCOL_TYPES, "protocol.")


def read_config(run: Path) -> dict | None:
    """A run's config.json, or None where there is none; a UserError naming the file where it is
    refused (see `untrusted`) or not what the harness writes (`config_problem`)."""
    path = Path(run) / "config.json"
    if not path.exists():
        return None
    try:
        meta = untrusted.load_json(path)
    except untrusted.Refused as e:
        raise UserError(str(e)) from None
    except (OSError, ValueError):
        meta = None
    if not isinstance(meta, dict):
        raise UserError(f"{path}: not a readable JSON object")
    problem = config_problem(meta)
    if problem is not None:
        raise UserError(f"{path}: {problem}"[:300])
    return meta


def planned_steps(run: Path) -> int | None:
    """The steps a run's config.json plans, or None where it has none it can read (a report says
    so of the run itself)."""
    try:
        meta = read_config(run)
    except UserError:
        return None
    return None if meta is None else meta["config"].get("steps")  # checked to be a whole number where given


def evaluated_to_its_end(run: Path) -> int | None:
    """The last step a run's evals.parquet holds where it reaches the steps its config.json plans
    (read and checked as `load` reads it), else None."""
    planned = planned_steps(run)
    if planned is None or not (run / "evals.parquet").exists():
        return None
    try:
        frame = read_rows(run / "evals.parquet", EVAL_SCHEMA, MAX_ROWS)
    except ValueError:
        return None
    if evals_problem(frame, planned) is not None or frame["step"].max() < planned:
        return None
    return int(frame["step"].max())


def last_evaluated(run: Path) -> int | None:
    """The last step a run's evals.parquet holds, read as `load` reads it, or None where it has none
    that reads."""
    try:
        frame = read_rows(run / "evals.parquet", EVAL_SCHEMA, MAX_ROWS)
    except ValueError:  # no file, or one `load` refuses
        return None
    return None if frame.empty else int(frame["step"].max())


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


def check_tree(root: Path) -> None:
    """Refuse a results folder that holds a symlink leading outside it, or one that stands for
    anything but a file the harness only reads.

    Results folders are shared, downloaded and committed: a link in one (a run folder, a
    config.json, a log) would make a command read, write or delete files elsewhere on this
    machine, and a linked folder that stays inside (`seed=1` to `seed=0`) would make it replace
    one run's files with another's. Every command checks the folders it touches with this
    before it reads or writes anything in them. A link to a file that stays inside is read as
    the file; writing a file replaces the link (`atomic_write`), never what it points to. Logs
    are the exception, appended to in place, so a linked log is refused too, a hard link among them.
    """
    root = Path(root)
    if not root.exists():
        return
    top = root.resolve()
    for folder, dirs, files in os.walk(root):  # does not descend into linked folders
        for name in dirs + files:
            path = Path(folder) / name
            if path.is_symlink():
                target = path.resolve()
                if not target.is_relative_to(top):
                    raise UserError(f"{path} is a symlink to {target}, outside {root}; the harness follows no link "
                                    "out of a results folder: remove it, or copy what it points to")
                if not path.is_file() or path.parent.name == "logs":
                    raise UserError(f"{path} is a symlink to {target}; the harness writes into a results folder's "
                                    "folders and logs and never through a link: make it a copy of its own, or "
                                    "remove it")
            elif path.parent.name == "logs" and path.is_file() and (links := path.stat().st_nlink) > 1:
                # A hard link names no path outside, but appending writes wherever its other names are.
                raise UserError(f"{path} is a hard link (one file of {links} names); the harness appends to a log in "
                                "place and never to a file shared with another path: make it a copy of its own, or "
                                "remove it")


def check_output(folder: Path) -> None:
    """Refuse a folder to write into (a report's, an export's) that is a file or a link, or that
    holds links `check_tree` refuses: one command's output must not land in another's folder."""
    folder = Path(folder)
    if folder.is_symlink():
        raise UserError(f"{folder} is a symlink to {folder.resolve()}; give the folder it points to, or another")
    if folder.exists() and not folder.is_dir():
        raise UserError(f"{folder} is a file; give a folder to write into")
    check_tree(folder)


# The one rule for a name that becomes a folder's (a suite's, an agent's, a variant's): ASCII, so that
# every file system keeps it as written, and never starting with '.' or '-'.
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
# Tasks are dm_control's names, humanoid_CMU-stand among them, or gym:[module:]<id> of a Gymnasium
# id without a namespace (harness.gymenv).
TASK = r"[A-Za-z0-9_]+-[A-Za-z0-9_]+|gym:(?:[A-Za-z_][A-Za-z0-9_.]*:)?[A-Za-z0-9][A-Za-z0-9_.-]*"
RUN_PARTS = re.compile(rf"agent=({NAME.pattern})/task=({TASK})/seed=(0|[1-9][0-9]*)")


def run_id(run: Path) -> tuple[str, str, int] | None:
    """(agent, task, seed) from a run folder's last three names, or None if they are not a run's."""
    match = RUN_PARTS.fullmatch("/".join(Path(run).parts[-3:]))
    return (match[1], match[2], int(match[3])) if match else None


def runs_of(directory: Path, task: str, seed: int | None = None) -> list[Path]:
    """Every agent's run folders of `task` (and `seed`, where given) under a suite's results folder;
    folders whose names are not a run's are left out, as `run_dirs` leaves them out."""
    found = (Path(directory) / "runs").glob(f"agent=*/task={task}/seed={'*' if seed is None else seed}")
    return [path for path in sorted(found) if run_id(path) is not None and path.is_dir()]


def run_dirs(root: Path) -> list[Path]:
    """Every run folder under a suite's results folder, after `check_tree`; a UserError where there
    are none. Folders whose names are not a run's are left out with a warning."""
    check_tree(root)
    runs = []
    for path in sorted((Path(root) / "runs").glob("agent=*/task=*/seed=*")):
        if run_id(path) is None or not path.is_dir():
            warnings.warn(f"{path} is not a run folder (agent=<name>/task=<domain-task or gym:id>/seed=<n>); left out",
                          stacklevel=2)
        else:
            runs.append(path)
    if not runs:
        raise UserError(f"no runs under {root} (expected {root}/runs/agent=*/task=*/seed=*)")
    return runs


RESULT_FILES = ("config.json", "status.json", "evals.parquet", "train.parquet")
LATER_FILES = ("values.parquet",)  # results files of runs made since they exist: copied where present
SCHEMAS = {"evals": EVAL_SCHEMA, "train": TRAIN_SCHEMA, "values": VALUE_SCHEMA}
# Rows read from one run's evals, train or values file. Our longest runs write about 3,000 (3M steps:
# 301 evaluations of 10 episodes, 3,000 training episodes). A report's time grows faster than the
# evaluations it reads: 20,000 of one run take it about 90 s of CPU time; 100,000 did not finish
# in 15 minutes on a busy machine.
MAX_ROWS = 20_000


@contextlib.contextmanager
def staged(dest: Path) -> Iterator[Path]:
    """A new hidden folder in `dest` to write files into. When the block ends, every file written
    there moves to the same place under `dest`, replacing what is there (a link there is replaced,
    never written through); where the block fails writing (a full disk), what it wrote is deleted,
    `dest` is as it was, and a UserError says so.

    The files are complete and synced before the first one moves, and a move writes no data, so
    a full disk cannot tear what `dest` holds. A kill during the moves can leave some files new
    and others old; the command that wrote them can be run again.
    """
    dest = Path(dest)
    made = not dest.exists()
    stage = None
    try:
        try:
            dest.mkdir(parents=True, exist_ok=True)
            stage = Path(tempfile.mkdtemp(prefix=".staged-", dir=dest))
            yield stage
            files = sorted(p.relative_to(stage) for p in stage.rglob("*") if not p.is_dir())
            for rel in files:
                with open(stage / rel, "rb+") as f:
                    os.fsync(f.fileno())
        except OSError as e:
            raise UserError(f"cannot write {dest}: {e.strerror or e}; nothing there was changed") from None
        in_the_way = [dest / part for rel in files for part in rel.parents[:-1]
                      if (dest / part).exists() and not (dest / part).is_dir()]
        in_the_way += [dest / rel for rel in files if (dest / rel).is_dir()]
        if in_the_way:
            raise UserError(f"{in_the_way[0]} is in the way of a file to write there; nothing there was changed")
        moved = 0
        try:
            for rel in files:
                (dest / rel).parent.mkdir(parents=True, exist_ok=True)
                os.replace(stage / rel, dest / rel)
                moved += 1
        except OSError as e:
            raise UserError(f"cannot move files into {dest} ({e.strerror}): {moved} of {len(files)} are in place; "
                            "run the same command again") from None
    finally:
        if stage is not None:
            shutil.rmtree(stage, ignore_errors=True)
        if made and dest.is_dir() and not any(dest.iterdir()):
            dest.rmdir()


def export_done(root: Path, dest: Path, done: Callable[[Path], bool],
                add: Callable[[Path, Path], object] = lambda run, target: None) -> tuple[list[Path], list[Path]]:
    """Copy each done run's RESULT_FILES to the same place under `dest`, leaving checkpoints,
    policy files and recordings behind: what a results commit needs. `add(run, target)` writes more
    of a run's files into its copy (`policy.export`: the final actor, converted); an exported run's
    `policy/` then holds only what this export put there. Returns (copied, not done) runs; a done
    run missing one of the files is left out with a warning naming it. `done(run)` says whether a
    run is done: runstate's to decide, and runstate imports this module. Every file is copied
    before any reaches `dest` (`staged`)."""
    check_output(dest)
    if Path(dest).exists() and Path(root).exists() and os.path.samefile(dest, root):
        raise UserError(f"{dest} is the results folder {root} itself; give another folder")
    copied, left = [], []
    runs = run_dirs(root)
    with staged(dest) as stage:
        for run in runs:
            if not done(run):
                left.append(run)
                continue
            odd = [(name, what) for name in RESULT_FILES + LATER_FILES if (what := untrusted.not_plain(run / name))]
            if odd:
                warnings.warn(f"{run / odd[0][0]} is {odd[0][1]}, not a plain file; left out", stacklevel=2)
                left.append(run)
                continue
            missing = [name for name in RESULT_FILES if not (run / name).is_file()]
            if missing:
                warnings.warn(f"{run} is done but has no {', '.join(missing)}; left out", stacklevel=2)
                left.append(run)
                continue
            # A run restarted from step 0 (its machine lost) must not replace the further evaluations
            # an earlier export of it keeps: those are its only copy until the restart passes them.
            there, here = last_evaluated(Path(dest) / run.relative_to(root)), last_evaluated(run)
            if there is not None and (here is None or here < there):
                warnings.warn(f"{Path(dest) / run.relative_to(root)} is evaluated to step {there:,} and {run} only "
                              f"to {'no step' if here is None else f'step {here:,}'}; the further copy is kept",
                              stacklevel=2)
                left.append(run)
                continue
            names = RESULT_FILES + tuple(n for n in LATER_FILES if (run / n).is_file())
            # What a report would refuse to read is not copied either: a sparse file of a terabyte
            # takes no room where it is, and all of it in a copy.
            large = [name for name in names if (run / name).stat().st_size > untrusted.read_limit(run / name)]
            if large:
                path = run / large[0]
                warnings.warn(f"{path} is {path.stat().st_size:,} bytes, more than the {untrusted.read_limit(path):,} "
                              "read from a results file; left out", stacklevel=2)
                left.append(run)
                continue
            target = stage / run.relative_to(root)
            target.mkdir(parents=True)
            for name in names:
                shutil.copyfile(run / name, target / name)
            add(run, target)
            copied.append(Path(dest) / run.relative_to(root))
        written = {p.relative_to(stage) for p in stage.rglob("*")}
    for run in copied:
        for stale in (run / "policy").glob("*"):
            if stale.relative_to(dest) not in written and stale.is_file():
                stale.unlink()
    return copied, left


def impossible_values(frame: pd.DataFrame) -> str | None:
    """What no run of ours writes, said in a few words, or None: a return that is not a finite number
    (a diverged run stops first), an infinite value in any column, a temperature that is not
    positive. A foreign file may hold them, and one such row turns its cell's means, intervals and
    log axes into NaN."""
    def count(n: int, what: str) -> str:
        return f"{n} {what}{'s' if n > 1 else ''}"

    returns = int((~frame["return"].map(math.isfinite)).sum())
    if returns:
        return count(returns, "return") + " not a finite number"
    numbers = frame.select_dtypes("number")
    infinite = [c for c in numbers if numbers[c].map(math.isinf).any()]
    if infinite:
        return f"infinite values in {', '.join(infinite)}"
    cold = int((frame["alpha"] <= 0).sum()) if "alpha" in frame else 0
    return count(cold, "temperature") + " not above 0" if cold else None


def evals_problem(frame: pd.DataFrame, planned: int | None) -> str | None:
    """What no run's evals.parquet holds, said in a few words, or None: no rows (a run writes its
    file at its first evaluation, step 0), a step outside 0..planned (its config's steps; only the
    lower bound where its config cannot be read), or an episode of one evaluation twice."""
    if frame.empty:
        return "no rows"
    steps = frame["step"]
    if steps.min() < 0 or (planned is not None and steps.max() > planned):
        bound = "on" if planned is None else f"to the {planned:,} it plans"
        return f"steps from {steps.min():,} to {steps.max():,}; a run evaluates from step 0 {bound}"
    twice = frame.duplicated(["step", "episode"])
    if twice.any():
        step, episode = frame.loc[twice.idxmax(), ["step", "episode"]]
        return f"episode {episode} of the evaluation at step {step:,} more than once"
    return None


IDENTIFYING = ("agent", "task", "seed", "step", "episode")  # columns no row of ours leaves empty


def schema_problem(table: pa.Table, schema: pa.Schema) -> str | None:
    """What keeps a table from being read as `schema`, or None: a missing column, one of another
    kind (text where a number goes; any width of integer or float is read as the schema's), or an
    empty value in a column that identifies a row."""
    missing = [f.name for f in schema if f.name not in table.column_names]
    if missing:
        return f"no column {', '.join(missing)}"
    for field in schema:
        kind = table.schema.field(field.name).type
        fits = (kind == field.type or pa.types.is_null(kind)
                or (pa.types.is_integer(field.type) and pa.types.is_integer(kind))
                or (pa.types.is_floating(field.type) and (pa.types.is_floating(kind) or pa.types.is_integer(kind)))
                or (pa.types.is_string(field.type) and pa.types.is_large_string(kind)))
        if not fits:
            return f"column {field.name} is {kind}, not {field.type}"
        if field.name in IDENTIFYING and table[field.name].null_count:
            return f"column {field.name} has empty values"
    return None


def read_rows(path: Path, schema: pa.Schema, max_rows: int | None = None, numbers: bool = False) -> pd.DataFrame:
    """A parquet file's rows in exactly `schema`'s columns and types, and with `numbers` every other
    column of numbers it holds, as floats after them; a ValueError naming the file where it is refused
    (see `untrusted`), unreadable, not of the schema (`schema_problem`) or of more than `max_rows` rows."""
    try:
        table = untrusted.load_parquet(path)
        problem = schema_problem(table, schema)
        if max_rows is not None and table.num_rows > max_rows:
            problem = f"{table.num_rows:,} rows, more than the {max_rows:,} read from one run's file"
        if numbers and not problem:
            schema = pa.schema([*schema, *(pa.field(f.name, pa.float64()) for f in table.schema
                                           if f.name not in schema.names
                                           and (pa.types.is_integer(f.type) or pa.types.is_floating(f.type)))])
        rows = None if problem else table.select(schema.names).cast(schema).to_pandas()
    except (OSError, pa.ArrowException) as e:  # an integer too wide for int64 fails the cast
        raise ValueError(f"{path}: unreadable parquet ({str(e).splitlines()[0]})") from None
    if problem:
        raise ValueError(f"{path}: {problem}")
    return rows


def load(root: Path, kind: str = "evals") -> pd.DataFrame:
    """Every run's `evals` (or `train`, `values`) rows under a suite folder, as one DataFrame. Training
    rows hold, beside `TRAIN_SCHEMA`'s columns, every other column of numbers a run's train.parquet
    has (an agent's other declared metrics and its own, `own_column`), empty in the rows of runs without it.

    A file that cannot be read, is not of its schema or holds more than MAX_ROWS rows (`read_rows`),
    or holds another run's rows or values no run writes, is left out with a one-line warning naming
    it: one broken run must not cost a report over a hundred.
    """
    schema = SCHEMAS[kind]
    frames = []
    for run in run_dirs(root):
        path = run / f"{kind}.parquet"
        if not path.exists():
            continue
        try:
            frame = read_rows(path, schema, MAX_ROWS, numbers=kind == "train")
        except ValueError as e:
            warnings.warn(f"{e}; left out", stacklevel=2)
            continue
        agent, task, seed = run_id(run)
        if len(frame) and not ((frame["agent"] == agent) & (frame["task"] == task) & (frame["seed"] == seed)).all():
            warnings.warn(f"{path}: rows of another run than {agent}/{task}/seed={seed}; left out", stacklevel=2)
            continue
        problem = impossible_values(frame) or (evals_problem(frame, planned_steps(run)) if kind == "evals" else None)
        if problem:
            warnings.warn(f"{path}: {problem}; left out", stacklevel=2)
            continue
        frames.append(frame)
    if not frames:
        return pd.DataFrame(columns=schema.names)
    return pd.concat(frames, ignore_index=True)
