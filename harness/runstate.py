"""The state of a run, the one definition every command reads and writes.

    pending      planned, or stopped cleanly; `run` resumes it from its group's last checkpoint
    running      a live process holds its lock and trains it
    interrupted  status.json says running, but no live process holds the lock (killed): resumable
    done         trained to its step count
    failed       a seed diverged or its worker raised (reason says); `run --retry-failed` trains it again
    unknown      no readable status.json

`interrupted` and `unknown` are never written: they are what a reader sees. status.json is
written only by the transitions below, one per event of a run's life, each with the fields
that event knows.
"""

import math
import os
from datetime import datetime, timezone
from pathlib import Path

from harness import lock, store

WRITTEN = ("pending", "running", "done", "failed")
STATES = ("pending", "running", "interrupted", "done", "failed", "unknown")


def queue(run: Path) -> None:
    """This process planned the run and holds its lock: pending at the step it reached (a failed
    one too, for `--retry-failed`), without the reason or evaluation of its last state."""
    _write(run, "pending", read(run)["step"])


def start(run: Path, step: int) -> None:
    """Its group's loop starts training it, from `step` (0, or its group's checkpoint)."""
    _write(run, "running", step)


def progress(run: Path, step: int, last_eval_return: float | None) -> None:
    """Its group checkpointed at `step` and trains on."""
    _write(run, "running", step, last_eval_return=last_eval_return)


def stop(run: Path, step: int, last_eval_return: float | None) -> None:
    """Its group was asked to stop and checkpointed at `step`: pending, resumable from there."""
    _write(run, "pending", step, reason=f"interrupted at step {step}; run again to resume",
           last_eval_return=last_eval_return)


def finish(run: Path, step: int, last_eval_return: float | None) -> None:
    """Trained to its step count."""
    _write(run, "done", step, last_eval_return=last_eval_return)


def fail(run: Path, step: int, reason: str, last_eval_return: float | None) -> None:
    """The seed diverged at `step`. Its group trains on without it and writes this in place of each
    of its later transitions, so the failure stays."""
    _write(run, "failed", step, reason=reason, last_eval_return=last_eval_return)


def crash(run: Path, reason: str) -> None:
    """The worker training the run raised, or Ray lost it: failed at the step it reached, for
    `--retry-failed`; a seed that diverged before keeps its own reason."""
    st = read(run)
    if st["state"] != "failed":
        _write(run, "failed", st["step"], reason=reason)


def release(run: Path) -> None:
    """Its group was cancelled before it trained (a Ray task just starting may have said running
    already) or abandoned while it did: a run that says running is pending again at its step (its
    last checkpoint's); any other stays as it is."""
    st = read(run)
    if st["state"] in ("running", "interrupted"):
        _write(run, "pending", st["step"], reason="interrupted; run again to resume")


def _write(run: Path, state: str, step: int, **extra: object) -> None:
    now = datetime.now(timezone.utc).isoformat(timespec="seconds")
    store.write_json(run / "status.json", {"state": state, "step": step, "updated": now, **extra})


def read(run: Path) -> dict:
    """status.json with its `state` as a reader must see it (see the module's table); a status.json
    that is missing or malformed reads as `unknown`, with what is wrong as its reason."""
    st = store.read_json(run / "status.json")
    if st is None:
        # Results kept before the harness wrote status.json have none: evaluations that reach the
        # planned steps are the whole record of a done run. One that is there but unreadable is not.
        if not os.path.lexists(run / "status.json") and (end := store.evaluated_to_its_end(run)) is not None:
            return {"state": "done", "step": end, "reason": "no status.json; evaluated to its planned steps"}
        return {"state": "unknown", "step": 0, "reason": "no readable status.json"}
    problem = problem_with(st)
    if problem is not None:
        return {"state": "unknown", "step": 0, "reason": f"status.json: {problem}"}
    if st["state"] == "running" and lock.holder(run) is None:
        return {**st, "state": "interrupted", "reason": "no live owner; run the same command to resume"}
    return st


def state(run: Path) -> str:
    """The run's state as a reader sees it."""
    return read(run)["state"]


def finite(number: int | float) -> bool:
    """Whether a JSON number is a finite float: an integer past 10**308 is not one."""
    try:
        return math.isfinite(number)
    except OverflowError:
        return False


def problem_with(st: dict) -> str | None:
    if st.get("state") not in WRITTEN:
        return f"state must be one of {', '.join(WRITTEN)}, got {st.get('state')!r}"
    if not isinstance(st.get("step"), int) or isinstance(st["step"], bool) or not 0 <= st["step"] < 2**63:
        return f"step must be a non-negative integer, got {str(st.get('step'))[:40]}"
    last = st.get("last_eval_return")
    if last is not None and (not isinstance(last, (int, float)) or isinstance(last, bool) or not finite(last)):
        return f"last_eval_return must be a finite number, got {str(last)[:40]}"
    if not isinstance(st.get("reason", ""), str):
        return f"reason must be text, got {st['reason']!r}"
    return None
