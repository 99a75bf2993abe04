"""Run one group in a worker of either executor (the local pool, a Ray task): its log, its
progress to the driver, and the outcome as the driver reads it (None, an error, or a full disk)."""

import errno
import time
import traceback
from collections.abc import Callable
from pathlib import Path

from harness import runstate, store
from harness.loop import GroupSpec, train_group
from harness.loop import Progress as LoopProgress

# A full disk (or a file-size limit) stops a group without failing its runs; the driver then stops
# every group, since the others will not find space either, and the same command resumes.
DISK_FULL = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)
DISK_FULL_MARK = "disk full: "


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
            rate = "-" if p.steps_per_s is None else f"{p.steps_per_s:.0f}"
            write_log(f"{stamp} {p.group} seeds={spec.seeds} step={p.step}/{p.total} "
                      f"sps={rate} last_eval={p.last_eval} {p.event or ''}\n")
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


def mark_failed(spec: GroupSpec, reason: str) -> None:
    for seed in spec.seeds:
        try:
            runstate.crash(spec.run_dir(seed), reason)
        except OSError:
            pass  # unwritable (a full disk): it reads as interrupted, and resumes
