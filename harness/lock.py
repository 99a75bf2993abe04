"""Run locks: a `lock.json` in each run folder names the process training it.

The owner refreshes the file's modification time (its heartbeat) while it trains. A lock whose
owner is gone — a dead process on this host, or no heartbeat for STALE_S seconds from another
host — is taken over, so a run killed with SIGKILL never stays locked.
"""

import fcntl
import json
import os
import socket
import time
from pathlib import Path

from harness import untrusted

STALE_S = 60.0
MAX_PID = 1 << 22  # Linux's pid_max cannot exceed it
NAME = "lock.json"
GUARD = ".lock.guard"  # flocked while a process checks and takes the lock


def _me() -> dict:
    return {"host": socket.gethostname(), "pid": os.getpid(), "started": time.time()}


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _owner(path: Path) -> tuple[dict, float] | None:
    """The lock file's owner and age in seconds; None if there is none or it is not a lock."""
    try:
        owner = untrusted.load_json(path)
        age = time.time() - path.stat().st_mtime
    except (OSError, ValueError):
        return None
    if not (isinstance(owner, dict) and isinstance(owner.get("host"), str) and isinstance(owner.get("pid"), int)
            and not isinstance(owner["pid"], bool) and 0 < owner["pid"] <= MAX_PID):
        # Names no process that could be alive (os.kill takes 0 and -1 for groups of them): as good as stale.
        return None
    return owner, age


def holder(run: Path) -> dict | None:
    """The live owner of a run's lock, or None if it is free or stale."""
    found = _owner(Path(run) / NAME)
    if found is None:
        return None
    owner, age = found
    if owner["host"] == socket.gethostname():
        return owner if _alive(owner["pid"]) and age < STALE_S * 10 else None
    return owner if age < STALE_S else None


def acquire(run: Path) -> dict | None:
    """Take the lock of a run; returns None on success, else the owner who holds it.

    The check and the take happen under an exclusive `flock` of a guard file beside the lock,
    so of several processes that find the same stale lock exactly one takes it over (the
    kernel drops a dead process's flock, so the guard itself can never go stale).
    """
    path = Path(run) / NAME
    path.parent.mkdir(parents=True, exist_ok=True)
    mine = _me()
    with open(path.with_name(GUARD), "a") as guard:
        fcntl.flock(guard, fcntl.LOCK_EX)
        owner = holder(run)
        if owner is not None and (owner["host"], owner["pid"]) != (mine["host"], mine["pid"]):
            return owner
        tmp = path.with_name(f".{NAME}.{os.getpid()}")
        # 0o666: os.open's default, 0o777, makes it executable. O_NOFOLLOW: a link planted at this
        # predictable name must not have the lock written through it.
        fd = os.open(tmp, os.O_CREAT | os.O_TRUNC | os.O_WRONLY | os.O_NOFOLLOW, 0o666)
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(mine))
        os.replace(tmp, path)
    return None


def heartbeat(run: Path) -> None:
    try:
        os.utime(Path(run) / NAME)
    except FileNotFoundError:
        pass


def release(run: Path) -> None:
    path = Path(run) / NAME
    found = _owner(path)
    if found is not None and (found[0]["host"], found[0]["pid"]) == (socket.gethostname(), os.getpid()):
        path.unlink(missing_ok=True)
