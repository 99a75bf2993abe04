"""Plan a suite into run groups and run them in a local process pool with a live display."""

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
    groups, skipped = [], []
    for agent in agents:
        for task in tasks:
            cfg = suite.config(agent, task, overrides)
            todo = []
            for seed in seeds:
                run = store.run_dir(root, suite.name, agent, task, seed)
                name = f"{agent}/{task}/seed={seed}"
                old = store.read_json(run / "config.json")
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
            if todo:
                groups.append(GroupSpec(suite.name, agent, task, todo, cfg, root, device))
    return Plan(groups, skipped)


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
                        elif child.name != lock.NAME:
                            child.unlink()
                    checkpoint.remove(g.checkpoint_path)
                status = store.read_json(run / "status.json") or {}
                runstate.write(run, "pending", status.get("step", 0))
            except OSError as e:
                for r in locked:
                    lock.release(r)
                raise UserError(f"cannot write results under {run}: {e.strerror}") from None
    return locked


# A local pool worker's channel to the driver and its stop request, set by the pool's initializer.
QUEUE: "mp.Queue | None" = None
STOP = threading.Event()


def _init_worker(q: "mp.Queue") -> None:
    """One torch thread; stop cleanly on SIGINT/SIGTERM; die with the parent process."""
    import torch

    global QUEUE
    QUEUE = q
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
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a", buffering=1) as f:
        last_line = 0.0

        def report(p: LoopProgress) -> None:
            nonlocal last_line
            send(p)
            now = time.time()
            if p.event or now - last_line > 30:
                stamp = time.strftime("%Y-%m-%d %H:%M:%S")
                f.write(f"{stamp} {p.group} seeds={spec.seeds} step={p.step}/{p.total} "
                        f"sps={p.steps_per_s:.0f} last_eval={p.last_eval} {p.event or ''}\n")
                last_line = now

        try:
            train_group(spec, report, should_stop)
            return None
        except Exception as e:
            f.write(traceback.format_exc())
            mark_failed(spec, f"{type(e).__name__}: {e}")
            return f"{spec.name}: {type(e).__name__}: {e} (see {log})"


def pool_task(spec: GroupSpec) -> str | None:
    """What the local pool runs: run_group with this worker's queue and stop request."""
    return run_group(spec, QUEUE.put, STOP.is_set)


def mark_failed(spec: GroupSpec, reason: str) -> None:
    for seed in spec.seeds:
        status = store.read_json(spec.run_dir(seed) / "status.json") or {}
        if status.get("state") != "failed":
            runstate.write(spec.run_dir(seed), "failed", status.get("step", 0), reason=reason)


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


def run_local(groups: list[GroupSpec], workers: int, console: Console, locked: list[Path]) -> tuple[list[str], bool]:
    """Run every group in a spawn-started pool; returns the errors and whether it was interrupted.

    The first Ctrl-C (or SIGTERM) asks every group to checkpoint at the end of its current
    episode and stop; a second one abandons them (they resume from their last checkpoint).
    """
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    interrupted = False
    # Both signals raise KeyboardInterrupt here, whatever this process inherited: a shell starts
    # background jobs with SIGINT ignored, and the workers (which set their own handlers) would
    # then stop while this process carried on as if they had finished.
    previous = {sig: signal.signal(sig, signal.default_int_handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker, initargs=(q,))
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
                    for fut in pending:
                        fut.cancel()
                    for proc in list(pool._processes.values()):
                        proc.terminate()  # SIGTERM: the worker's handler asks its group to stop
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
                    if error:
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
