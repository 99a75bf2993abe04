"""What identifies an agent's code, which a run's config.json records as `agent_code`: results of
other code are another configuration, which `run` refuses to mix with them.

    {"class": "my_sac:ScaledEntropySAC",
     "sources": {"agents.lanes": "<sha256>", "agents.nets": ..., "agents.sac": ..., "my_sac": ...},
     "package": {"name": "my-sac-pkg", "version": "0.1"}}   (a class an entry point registers)

`sources` hashes the file of every module the class is made of (`modules`). The harness's own
code is the git commit config.json records beside it; torch's and the other libraries' are their
versions.
"""

import hashlib
import inspect
import sys
from pathlib import Path

from agents import AGENTS
from harness import registry

# Code a version stands for, never hashed: Python's own modules, and torch's.
NOT_HASHED = frozenset(sys.stdlib_module_names) | {"builtins", "torch"}


def top(module: str) -> str:
    return module.partition(".")[0]


def modules(cls: type) -> list[str]:
    """The modules `cls` is made of: those of the class and of its bases, then, in each such
    module's own package, every module it takes a module, class or function from, and so on
    (agents.sac's agents.nets and agents.params); never `NOT_HASHED`'s. A module of another
    package that the code imports without subclassing from it is that package's version's to say."""
    found: list[str] = []
    todo = [c.__module__ for c in cls.__mro__]
    while todo:
        name = todo.pop()
        module = sys.modules.get(name)
        if name in found or top(name) in NOT_HASHED or module is None:
            continue
        found.append(name)
        for value in vars(module).values():
            used = value.__name__ if inspect.ismodule(value) else (
                value.__module__ if inspect.isclass(value) or inspect.isfunction(value) else None)
            if isinstance(used, str) and top(used) == top(name):
                todo.append(used)
    return sorted(found)


def digest(module: str) -> str | None:
    """sha256 of the module's file, or None for a module without one (a namespace package)."""
    path = getattr(sys.modules[module], "__file__", None)
    return hashlib.sha256(Path(path).read_bytes()).hexdigest() if path else None


def identity(name: str) -> dict:
    """What identifies the code of the agent `name` (any spelling), as config.json records it."""
    cls = registry.lookup(name).cls
    out: dict = {"class": f"{cls.__module__}:{cls.__qualname__}",
                 "sources": {module: digest(module) for module in modules(cls)}}
    point = registry.entry_points().get(registry.canonical(name)) if name not in AGENTS else None
    if point is not None and point.dist is not None:
        out["package"] = {"name": point.dist.name, "version": point.dist.version}
    return out


def difference(old: dict | None, new: dict) -> str:
    """What changed from the agent code a run recorded to `new`, in a few words; '' for nothing.
    A run made before config.json recorded it is of unknown code, never taken for the same. What
    the run recorded comes from a file and is shown escaped and cut (`shown`), the first few changes."""
    if old is None:
        return "agent code: not recorded (a run of a harness before config.json kept it) -> recorded"
    changes = []
    if old.get("class") != new["class"]:
        changes.append(f"agent class: {shown(old.get('class'))} -> {new['class']}")
    if old.get("package") != new.get("package"):
        def package(code: dict) -> str:
            if not isinstance(code.get("package"), dict):
                return "none"
            return f"{shown(code['package'].get('name'))} {shown(code['package'].get('version'))}"
        changes.append(f"agent package: {package(old)} -> {package(new)}")
    before, after = old.get("sources", {}), new["sources"]
    for module in sorted(set(before) | set(after)):
        if module not in after:
            changes.append(f"agent code: no longer uses {shown(module)}")
        elif module not in before:
            changes.append(f"agent code: now also uses {module}")
        elif before[module] != after[module]:
            changes.append(f"agent code: {module} changed (sha256 {shown(before[module], 12)} -> {after[module][:12]})")
    more = f", and {len(changes) - SHOWN_CHANGES} more" if len(changes) > SHOWN_CHANGES else ""
    return ", ".join(changes[:SHOWN_CHANGES]) + more


SHOWN_CHANGES = 3


def shown(value: object, width: int = 60) -> str:
    """A value read from a results folder, as one line of at most about `width` characters: text that
    is not printable (a newline, a terminal escape) shown as Python writes it, escaped."""
    text = str(value)
    cut = text[:width] + ("..." if len(text) > width else "")
    return cut if cut.isprintable() else repr(cut)
