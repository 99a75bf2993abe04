"""Run locks: a `lock.json` in each run folder names the process training it.

The owner refreshes the file's modification time (its heartbeat) while it trains. A lock whose
owner is gone — a dead process on this host, or no heartbeat for STALE_S seconds from another
host — is taken over, so a run killed with SIGKILL never stays locked.
"""

import json
import os
import socket
import time
from pathlib import Path

STALE_S = 60.0
NAME = "lock.json"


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


def holder(run: Path) -> dict | None:
    """The live owner of a run's lock, or None if it is free or stale."""
    path = Path(run) / NAME
    try:
        owner = json.loads(path.read_text())
        age = time.time() - path.stat().st_mtime
    except (FileNotFoundError, NotADirectoryError, json.JSONDecodeError):
        return None
    if owner.get("host") == socket.gethostname():
        return owner if _alive(owner["pid"]) and age < STALE_S * 10 else None
    return owner if age < STALE_S else None


def acquire(run: Path) -> dict | None:
    """Take the lock of a run; returns None on success, else the owner who holds it."""
    path = Path(run) / NAME
    path.parent.mkdir(parents=True, exist_ok=True)
    mine = _me()
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)  # os.open's default, 0o777, makes it executable
    except FileExistsError:
        owner = holder(run)
        if owner is not None and (owner["host"], owner["pid"]) != (mine["host"], mine["pid"]):
            return owner
        tmp = path.with_name(f".{NAME}.{os.getpid()}")
        tmp.write_text(json.dumps(mine))
        os.replace(tmp, path)  # take over a stale lock
    else:
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(mine))
    current = json.loads(path.read_text())
    if (current["host"], current["pid"]) != (mine["host"], mine["pid"]):
        return current  # another process took it over at the same moment
    return None


def heartbeat(run: Path) -> None:
    try:
        os.utime(Path(run) / NAME)
    except FileNotFoundError:
        pass


def release(run: Path) -> None:
    path = Path(run) / NAME
    try:
        owner = json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return
    if (owner.get("host"), owner.get("pid")) == (socket.gethostname(), os.getpid()):
        path.unlink(missing_ok=True)
