"""Run planned groups in a local process pool, with the live display (`harness.display`)."""

import multiprocessing as mp
import os
import queue
import signal
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path

from rich.console import Console

from harness import lock, runstate, workdir
from harness.display import Display
from harness.loop import GroupSpec
from harness.runner import DISK_FULL_MARK, mark_failed, run_group

# A local pool worker's channel to the driver and its two stop requests, set by the pool's
# initializer: its own signals (a Ctrl-C at the terminal reaches every process of the group), and
# the driver's event. Two, since a signal handler cannot safely set a multiprocessing Event.
QUEUE: "mp.Queue | None" = None
STOP = threading.Event()
DRIVER_STOP: "mp.synchronize.Event | None" = None
# After a stop request, how long a group may send no word (progress comes about once a second,
# and an evaluation between two words takes seconds) before it is taken to be stuck in agent code.
STOP_GRACE_S = 60.0


@dataclass(frozen=True)
class Worker:
    """A pool worker's first message to the driver: its process, which the driver ends where the
    group it trains does not stop when asked."""

    pid: int


def _init_worker(q: "mp.Queue", driver_stop: "mp.synchronize.Event", searched: tuple[str, list[str]] | None) -> None:
    """One torch thread; the parent's search for user-named modules (`harness.workdir`); stop cleanly
    on SIGINT/SIGTERM or the driver's request; die with the parent process."""
    import torch

    global QUEUE, DRIVER_STOP
    QUEUE, DRIVER_STOP = q, driver_stop
    if searched is not None:
        workdir.search(*searched)
    torch.set_num_threads(1)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: STOP.set())
    parent = os.getppid()
    q.put(Worker(os.getpid()))

    def watch_parent() -> None:
        # A worker whose parent was killed (SIGKILL, power loss) must not go on writing files
        # that the next `harness run` will own.
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch_parent, daemon=True).start()


def pool_task(spec: GroupSpec) -> str | None:
    """What the local pool runs: run_group with this worker's queue and stop request."""
    return run_group(spec, QUEUE.put, lambda: STOP.is_set() or DRIVER_STOP.is_set())


def stop_all(stop: "mp.synchronize.Event", pending: set) -> None:
    """Cancel the groups not started; ask the running ones to checkpoint and stop."""
    for fut in pending:
        fut.cancel()
    stop.set()  # every worker's group sees it at the end of its episode


def end_workers(pids: list[int]) -> None:
    """Kill the pool's workers: every file they write is moved into place whole, so a run loses
    only what it did since its last checkpoint."""
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def run_local(groups: list[GroupSpec], workers: int, console: Console, locked: list[Path]) -> tuple[list[str], bool]:
    """Run every group in a spawn-started pool; returns the errors and whether it was interrupted.

    The first Ctrl-C (or SIGTERM) asks every group to checkpoint at the end of its current
    episode and stop. Groups that stay silent for STOP_GRACE_S after that (an agent's `update`
    that never returns), or all of them at a second Ctrl-C, are abandoned: their workers are
    ended, and their runs are pending again, to resume from their last checkpoint.
    """
    workdir.spawn_safely()
    ctx = mp.get_context("spawn")
    q, stop = ctx.Queue(), ctx.Event()
    requests: list[float] = []  # when each SIGINT or SIGTERM came
    # Both signals only note the request, whatever this process inherited: a shell starts
    # background jobs with SIGINT ignored, and the workers (which set their own handlers) would
    # then stop while this process carried on as if they had finished. The loop below acts on
    # it, so that no KeyboardInterrupt lands inside the pool's own threads and queues.
    previous = {sig: signal.signal(sig, lambda *_: requests.append(time.monotonic()))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                               initargs=(q, stop, workdir.searched()))
    stopping: float | None = None  # when the groups were asked to stop
    pids: list[int] = []
    heard = {g.name: time.monotonic() for g in groups}  # when each group last sent word
    abandoned: list[GroupSpec] = []
    try:
        with Display(groups, console, locked) as display:
            futures = {pool.submit(pool_task, g): g for g in groups}
            pending = set(futures)
            while pending:
                finished, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
                if requests and stopping is None:
                    stopping = time.monotonic()
                    display.log(f"stopping: each group checkpoints at the end of its episode (one silent for "
                                f"{STOP_GRACE_S:.0f} s is abandoned; Ctrl-C again to abandon all now; an abandoned "
                                "group resumes from its last checkpoint)")
                    stop_all(stop, pending)
                while True:
                    try:
                        message = q.get_nowait()
                    except queue.Empty:
                        break
                    if isinstance(message, Worker):
                        pids.append(message.pid)
                    else:
                        heard[message.group] = time.monotonic()
                        display.show(message)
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
                        if stopping is None:
                            stopping = time.monotonic()
                            display.log("stopping every group: the disk is full (their last checkpoints are kept)")
                            stop_all(stop, pending)
                    elif error:
                        display.fail(error)
                running = [futures[fut] for fut in pending]
                now = time.monotonic()
                if stopping is not None and running and (len(requests) > 1 or all(
                        now - max(stopping, heard[g.name]) > STOP_GRACE_S for g in running)):
                    for g in running:
                        display.log(f"{g.name}: abandoned, still running {now - stopping:.0f} s after the stop "
                                    "request; its runs resume from their last checkpoint")
                    end_workers(pids)
                    abandoned = running
                    break
                display.tick()
    finally:
        # Abandoned workers are dead: waiting reaps them, before their runs are released.
        pool.shutdown(wait=bool(abandoned) or stopping is None or not pending, cancel_futures=True)
        for g in abandoned:
            for seed in g.seeds:
                runstate.release(g.run_dir(seed))
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        for run in locked:
            lock.release(run)
    return display.errors, stopping is not None


def default_workers() -> int:
    return os.cpu_count() or 1
