"""Plan a suite into run groups and run them in a local process pool with a live display."""

import errno
import multiprocessing as mp
import os
import queue
import shutil
import signal
import threading
import time
import traceback
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from harness import checkpoint, lock, runstate, store
from harness.config import config_hash
from harness.errors import UserError
from harness.loop import GroupSpec, train_group
from harness.loop import Progress as LoopProgress
from harness.suite import Suite


@dataclass
class Plan:
    groups: list[GroupSpec]
    skipped: list[str] = field(default_factory=list)  # "agent/task/seed=s: why"


def config_diff(old: dict, new: dict) -> str:
    keys = sorted(set(old) | set(new))
    return ", ".join(f"{k}: {old.get(k)!r} -> {new.get(k)!r}" for k in keys if old.get(k) != new.get(k))


def plan(suite: Suite, seeds: list[int], agents: list[str], tasks: list[str], overrides: dict,
         root: Path, force: bool, retry_failed: bool, device: str) -> Plan:
    """Which seeds of which (agent, task) still need training; refuse to mix configurations.

    Done runs are skipped, and so are failed ones unless `retry_failed` (which trains only
    those); runs another live process holds the lock of are left to it.
    """
    store.check_tree(Path(root) / suite.name)
    groups, skipped = [], []
    for agent in agents:
        for task in tasks:
            cfg = suite.config(agent, task, overrides)
            todo = []
            for seed in seeds:
                run = store.run_dir(root, suite.name, agent, task, seed)
                name = f"{agent}/{task}/seed={seed}"
                try:
                    old = store.read_config(run)
                except UserError as e:
                    if not force:
                        raise UserError(f"{e}; use --force to replace the run") from None
                    old = None
                state = runstate.read(run)["state"]
                if old is not None and old.get("config_hash") != config_hash(cfg) and not force:
                    raise UserError(
                        f"{run} holds results of a different configuration ({config_diff(old['config'], cfg)}); "
                        "use --force to replace them or --out for a new results folder")
                owner = lock.holder(run)
                if owner is not None:
                    skipped.append(f"{name}: being trained by pid {owner['pid']} on {owner['host']}")
                elif force:
                    todo.append(seed)
                elif state == "done":
                    skipped.append(f"{name}: done")
                elif state == "failed" and not retry_failed:
                    skipped.append(f"{name}: failed (use --retry-failed)")
                elif state == "failed" or not retry_failed:
                    todo.append(seed)
                else:
                    skipped.append(f"{name}: {state}, not failed (--retry-failed trains only failed runs)")
            if todo:
                groups.append(GroupSpec(suite.name, agent, task, todo, cfg, root, device,
                                        suite.base(agent) if agent != suite.base(agent) else "",
                                        suite.overrides(agent)))
    return Plan(groups, skipped)


def sweep_checkpoints(root: Path, suite: str, agents: list[str], tasks: list[str]) -> list[Path]:
    """Remove checkpoints left behind by groups whose runs are all done and free: a kill during a
    finished group's clean-up can leave one (or a torn `.prev`), and no later run would train it."""
    removed = []
    for agent in agents:
        for task in tasks:
            for path, seeds in store.group_checkpoints(root, suite, agent, task):
                runs = [store.run_dir(root, suite, agent, task, s) for s in seeds]
                if all(runstate.read(r)["state"] == "done" and lock.holder(r) is None for r in runs):
                    shutil.rmtree(path, ignore_errors=True)
                    removed.append(path)
    return removed


def prepare(groups: list[GroupSpec], force: bool) -> list[Path]:
    """Lock every planned run, clear forced ones and mark them pending; returns the locked runs."""
    locked = []
    for g in groups:
        for seed in g.seeds:
            run = g.run_dir(seed)
            try:
                owner = lock.acquire(run)
                if owner is not None:
                    raise UserError(f"{run} was just taken by pid {owner['pid']} on {owner['host']}")
                locked.append(run)
                if force:
                    for child in run.iterdir():
                        if child.is_dir():
                            shutil.rmtree(child)
                        elif child.name not in (lock.NAME, lock.GUARD):
                            child.unlink()
                    checkpoint.remove(g.checkpoint_path)
                runstate.write(run, "pending", runstate.read(run)["step"])
            except OSError as e:
                for r in locked:
                    lock.release(r)
                raise UserError(f"cannot write results under {run}: {e.strerror}") from None
    return locked


# A full disk (or a file-size limit) stops a group without failing its runs; the driver then stops
# every group, since the others will not find space either, and the same command resumes.
DISK_FULL = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)
DISK_FULL_MARK = "disk full: "

# A local pool worker's channel to the driver and its two stop requests, set by the pool's
# initializer: its own signals (a Ctrl-C at the terminal reaches every process of the group), and
# the driver's event. Two, since a signal handler cannot safely set a multiprocessing Event.
QUEUE: "mp.Queue | None" = None
STOP = threading.Event()
DRIVER_STOP: "mp.synchronize.Event | None" = None


def _init_worker(q: "mp.Queue", driver_stop: "mp.synchronize.Event") -> None:
    """One torch thread; stop cleanly on SIGINT/SIGTERM or the driver's request; die with the parent process."""
    import torch

    global QUEUE, DRIVER_STOP
    QUEUE, DRIVER_STOP = q, driver_stop
    torch.set_num_threads(1)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: STOP.set())
    parent = os.getppid()

    def watch_parent() -> None:
        # A worker whose parent was killed (SIGKILL, power loss) must not go on writing files
        # that the next `harness run` will own.
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch_parent, daemon=True).start()


def run_group(spec: GroupSpec, send: Callable[[LoopProgress], None],
              should_stop: Callable[[], bool]) -> str | None:
    """Train one group in a worker, sending its progress to the driver; returns None, or the
    error that ended it. Both executors (the local pool here, Ray) call this."""
    if should_stop():
        # The pool hands groups to its workers before they start, so a stop can come after this
        # group left the driver: it must not start (its runs stay as they are, pending).
        return None
    log = store.log_path(spec.root, spec.suite, spec.agent, spec.task)
    try:
        log.parent.mkdir(parents=True, exist_ok=True)
        f = open(log, "a", buffering=1)
    except OSError as e:
        return f"{spec.name}: cannot write its log {log}: {e.strerror}"
    last_line = 0.0

    def write_log(text: str) -> None:
        try:
            f.write(text)
        except OSError:
            pass  # a full disk: the log is the first file to lose, the results must not be

    def report(p: LoopProgress) -> None:
        nonlocal last_line
        send(p)
        now = time.time()
        if p.event or now - last_line > 30:
            stamp = time.strftime("%Y-%m-%d %H:%M:%S")
            write_log(f"{stamp} {p.group} seeds={spec.seeds} step={p.step}/{p.total} "
                      f"sps={p.steps_per_s:.0f} last_eval={p.last_eval} {p.event or ''}\n")
            last_line = now

    try:
        train_group(spec, report, should_stop)
        return None
    except OSError as e:
        if e.errno not in DISK_FULL:
            write_log(traceback.format_exc())
            mark_failed(spec, f"{type(e).__name__}: {e}")
            return f"{spec.name}: {type(e).__name__}: {e} (see {log})"
        # Nothing is wrong with the run: its last checkpoint and every file before stay intact.
        return f"{DISK_FULL_MARK}{spec.name}: stopped: {e.strerror} writing {e.filename or Path(spec.root) / spec.suite}"
    except Exception as e:
        write_log(traceback.format_exc())
        mark_failed(spec, f"{type(e).__name__}: {e}")
        return f"{spec.name}: {type(e).__name__}: {e} (see {log})"
    finally:
        try:
            f.close()
        except OSError:
            pass


def pool_task(spec: GroupSpec) -> str | None:
    """What the local pool runs: run_group with this worker's queue and stop request."""
    return run_group(spec, QUEUE.put, lambda: STOP.is_set() or DRIVER_STOP.is_set())


def mark_failed(spec: GroupSpec, reason: str) -> None:
    for seed in spec.seeds:
        status = runstate.read(spec.run_dir(seed))
        if status["state"] != "failed":
            try:
                runstate.write(spec.run_dir(seed), "failed", status["step"], reason=reason)
            except OSError:
                pass  # unwritable (a full disk): it reads as interrupted, and resumes


class Display:
    """The live display of both executors: a bar per group, event lines, lock heartbeats.

    One place for it, so a suite looks the same whether its groups run here or on Ray.
    """

    def __init__(self, groups: list[GroupSpec], console: Console, locked: list[Path]) -> None:
        columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                   TextColumn("{task.fields[sps]:>5.0f} steps/s  eval {task.fields[last_eval]}"),
                   TimeRemainingColumn())
        self.bar = Progress(*columns, console=console, refresh_per_second=2)
        self.overall = self.bar.add_task(f"[bold]all {len(groups)} groups",
                                         total=sum(g.config["steps"] for g in groups), sps=0.0, last_eval="")
        self.rows = {g.name: self.bar.add_task(f"{g.name} seeds {','.join(map(str, g.seeds))}",
                                               total=g.config["steps"], sps=0.0, last_eval="-") for g in groups}
        self.done_steps = {g.name: 0 for g in groups}
        self.locked = locked
        self.errors: list[str] = []
        self.last_beat = 0.0

    def __enter__(self) -> "Display":
        self.bar.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self.bar.__exit__(*exc)

    def log(self, text: str) -> None:
        self.bar.console.log(text)

    def show(self, p: LoopProgress) -> None:
        self.bar.update(self.rows[p.group], completed=p.step, sps=p.steps_per_s)
        if p.last_eval is not None:
            self.bar.update(self.rows[p.group], last_eval=f"{p.last_eval:.1f}")
        self.done_steps[p.group] = p.step
        if p.event:
            self.log(f"{p.group}: {p.event}")

    def fail(self, error: str) -> None:
        self.errors.append(error)
        self.log(f"[red]failed[/red] {error}")

    def tick(self) -> None:
        """Refresh the total and, every 10 s, the heartbeat of every lock this process holds."""
        self.bar.update(self.overall, completed=sum(self.done_steps.values()))
        if time.time() - self.last_beat > 10:
            for run in self.locked:
                lock.heartbeat(run)
            self.last_beat = time.time()


def stop_all(stop: "mp.synchronize.Event", pending: set) -> None:
    """Cancel the groups not started; ask the running ones to checkpoint and stop."""
    for fut in pending:
        fut.cancel()
    stop.set()  # every worker's group sees it at the end of its episode


def run_local(groups: list[GroupSpec], workers: int, console: Console, locked: list[Path]) -> tuple[list[str], bool]:
    """Run every group in a spawn-started pool; returns the errors and whether it was interrupted.

    The first Ctrl-C (or SIGTERM) asks every group to checkpoint at the end of its current
    episode and stop; a second one abandons them (they resume from their last checkpoint).
    """
    ctx = mp.get_context("spawn")
    q, stop = ctx.Queue(), ctx.Event()
    interrupted = False
    # Both signals raise KeyboardInterrupt here, whatever this process inherited: a shell starts
    # background jobs with SIGINT ignored, and the workers (which set their own handlers) would
    # then stop while this process carried on as if they had finished.
    previous = {sig: signal.signal(sig, signal.default_int_handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker, initargs=(q, stop))
    try:
        with Display(groups, console, locked) as display:
            futures = {pool.submit(pool_task, g): g for g in groups}
            pending = set(futures)
            while pending:
                try:
                    finished, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
                except KeyboardInterrupt:
                    if interrupted:
                        raise
                    interrupted = True
                    display.log("stopping: each group checkpoints at the end of its episode "
                                "(Ctrl-C again to abandon; the last checkpoint is kept)")
                    stop_all(stop, pending)
                    continue
                while True:
                    try:
                        display.show(q.get_nowait())
                    except queue.Empty:
                        break
                for fut in finished:
                    if fut.cancelled():
                        continue
                    try:
                        error = fut.result()
                    except Exception as e:  # the worker process itself died (killed, out of memory)
                        error = f"{futures[fut].name}: worker process died ({type(e).__name__})"
                        mark_failed(futures[fut], "worker process died; --retry-failed resumes from the last checkpoint")
                    if error and error.startswith(DISK_FULL_MARK):
                        display.errors.append(error)
                        display.log(error)
                        if not interrupted:
                            interrupted = True
                            display.log("stopping every group: the disk is full (their last checkpoints are kept)")
                            stop_all(stop, pending)
                    elif error:
                        display.fail(error)
                display.tick()
    finally:
        pool.shutdown(wait=not interrupted or not pending, cancel_futures=True)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        for run in locked:
            lock.release(run)
    return display.errors, interrupted


def default_workers() -> int:
    return os.cpu_count() or 1
