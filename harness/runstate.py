"""The state of a run, the one definition every command reads and writes.

    pending      planned, or stopped cleanly; `run` resumes it from its group's last checkpoint
    running      a live process holds its lock and trains it
    interrupted  status.json says running, but no live process holds the lock (killed): resumable
    done         trained to its step count
    failed       a seed diverged (reason says where); `run --retry-failed` trains it again
    unknown      no readable status.json

`interrupted` and `unknown` are never written: they are what a reader sees.
"""

from datetime import datetime, timezone
from pathlib import Path

from harness import lock, store

WRITTEN = ("pending", "running", "done", "failed")
STATES = ("pending", "running", "interrupted", "done", "failed", "unknown")


def write(run: Path, state: str, step: int, **extra: object) -> None:
    if state not in WRITTEN:
        raise ValueError(f"cannot write run state {state!r}; written states: {', '.join(WRITTEN)}")
    now = datetime.now(timezone.utc).isoformat(timespec="seconds")
    store.write_json(run / "status.json", {"state": state, "step": step, "updated": now, **extra})


def read(run: Path) -> dict:
    """status.json with its `state` as a reader must see it (see the module's table); a status.json
    that is missing or malformed reads as `unknown`, with what is wrong as its reason."""
    st = store.read_json(run / "status.json")
    if st is None:
        return {"state": "unknown", "step": 0, "reason": "no readable status.json"}
    problem = problem_with(st)
    if problem is not None:
        return {"state": "unknown", "step": 0, "reason": f"status.json: {problem}"}
    if st["state"] == "running" and lock.holder(run) is None:
        return {**st, "state": "interrupted", "reason": "no live owner; run the same command to resume"}
    return st


def problem_with(st: dict) -> str | None:
    if st.get("state") not in WRITTEN:
        return f"state must be one of {', '.join(WRITTEN)}, got {st.get('state')!r}"
    if not isinstance(st.get("step"), int) or isinstance(st["step"], bool) or st["step"] < 0:
        return f"step must be a non-negative integer, got {st.get('step')!r}"
    last = st.get("last_eval_return")
    if last is not None and (not isinstance(last, (int, float)) or isinstance(last, bool)):
        return f"last_eval_return must be a number, got {last!r}"
    if not isinstance(st.get("reason", ""), str):
        return f"reason must be text, got {st['reason']!r}"
    return None
