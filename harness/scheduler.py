"""Run planned groups in a local process pool, with the live display (`harness.display`)."""

import multiprocessing as mp
import os
import queue
import signal
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path

from rich.console import Console

from harness import lock
from harness.display import Display
from harness.loop import GroupSpec
from harness.runner import DISK_FULL_MARK, mark_failed, run_group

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


def pool_task(spec: GroupSpec) -> str | None:
    """What the local pool runs: run_group with this worker's queue and stop request."""
    return run_group(spec, QUEUE.put, lambda: STOP.is_set() or DRIVER_STOP.is_set())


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
