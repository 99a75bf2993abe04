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
    """status.json with its `state` as a reader must see it (see the module's table)."""
    st = store.read_json(run / "status.json")
    if not isinstance(st, dict) or st.get("state") not in WRITTEN:
        return {"state": "unknown", "step": 0, "reason": "no readable status.json"}
    if st["state"] == "running" and lock.holder(run) is None:
        return {**st, "state": "interrupted", "reason": "no live owner; run the same command to resume"}
    return st
