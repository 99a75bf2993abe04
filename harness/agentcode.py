"""What identifies an agent's code, which a run's config.json records as `agent_code`: results of
other code are another configuration, which `run` refuses to mix with them.

    {"class": "my_sac:ScaledEntropySAC",
     "sources": {"agents.lanes": "<sha256>", "agents.nets": ..., "agents.sac": ..., "my_sac": ...},
     "package": {"name": "my-sac-pkg", "version": "0.1"}}   (a class an entry point registers)

`sources` hashes the file of every module the class is made of (`modules`). The harness's own
code is the git commit config.json records beside it; torch's and the other installed libraries'
are their versions. A module imported from outside site-packages (a helper file beside the agent's,
a package installed in editable mode) has no version that follows its edits, so only its source can
say which code it was.
"""

import ast
import hashlib
import importlib.util
import inspect
import sys
from pathlib import Path

from agents import AGENTS
from harness import registry
from harness.untrusted import shown

# Code a version stands for, never hashed: Python's own modules, and torch's.
NOT_HASHED = frozenset(sys.stdlib_module_names) | {"builtins", "__main__", "torch"}
# The harness's own packages, which the git commit says: an import is never followed into them
# from another package (the agents' modules a class subclasses are hashed as its bases').
COMMITTED = frozenset({"agents", "harness"})


def top(module: str) -> str:
    return module.partition(".")[0]


def modules(cls: type) -> list[str]:
    """The modules `cls` is made of: those of the class and of its bases, then, in each such
    module's own package, every module it imports (read from its source, so that `from mypkg.consts
    import SCALE` and an import inside a function count) or takes a module, class or function from,
    and so on (agents.sac's agents.nets and agents.params); and the packages that hold them, whose
    `__init__` runs first, without what those import. Never `NOT_HASHED`'s. A module of another
    installed package that the code imports without subclassing from it is that package's version's
    to say; one it imports at import time from outside site-packages is followed (`unversioned`)."""
    found: list[str] = []
    todo = [c.__module__ for c in cls.__mro__]
    while todo:
        name = todo.pop()
        if name in found or top(name) in NOT_HASHED or path_of(name) is None:
            continue
        found.append(name)
        module = sys.modules.get(name)
        # What runs at import time (the module's own statements, its namespace) may lead out of its
        # package; an import inside a function only within it, since whether such an import has run
        # yet would make the hash depend on when it is taken.
        used = {(u, at_import) for u, at_import in imports(name)}
        for value in getattr(module, "__dict__", {}).values():
            used.add((value.__name__ if inspect.ismodule(value) else (
                value.__module__ if inspect.isclass(value) or inspect.isfunction(value) else None), True))
        todo += [u for u, at_import in used
                 if isinstance(u, str) and (top(u) == top(name) or at_import and unversioned(u))]
    packages = {".".join(name.split(".")[:i]) for name in found for i in range(1, name.count(".") + 1)}
    return sorted(set(found) | {p for p in packages if path_of(p) is not None})


def unversioned(module: str) -> bool:
    """Whether `module` is one the code has imported (a guarded import that failed, or one under
    `if TYPE_CHECKING:`, is not run here) from a file outside every site-packages folder, where
    pip installs what a version names, and not one of the harness's own (`COMMITTED`)."""
    path = getattr(sys.modules.get(module), "__file__", None)
    return (top(module) not in COMMITTED and isinstance(path, str) and Path(path).is_file()
            and not {"site-packages", "dist-packages"} & set(Path(path).parts))


def imports(name: str) -> list[tuple[str, bool]]:
    """The modules the source of module `name` imports, and `package.name` for each name a
    `from package import name` takes (a submodule, where it is one), relative imports resolved;
    each with whether the import runs when the module is imported (not inside a function)."""
    path = path_of(name)
    try:
        tree = ast.parse(Path(path).read_bytes()) if path else None
    except (OSError, SyntaxError, ValueError):
        return []
    package = name if Path(path or "").name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node, at_import in statements(tree) if tree else ():
        if isinstance(node, ast.Import):
            out += [(alias.name, at_import) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            try:
                base = importlib.util.resolve_name("." * node.level + (node.module or ""), package)
            except (ImportError, ValueError):
                continue
            out += [(base, at_import), *((f"{base}.{alias.name}", at_import) for alias in node.names)]
    return out


def statements(node: ast.AST, at_import: bool = True):
    """Every node under `node`, with whether it runs at import time: not within a function's body."""
    for child in ast.iter_child_nodes(node):
        inner = at_import and not isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
        yield child, inner
        yield from statements(child, inner)


def path_of(module: str) -> str | None:
    """The file of a module, loaded or not (a `from x import name` whose name is no module has none)."""
    loaded = sys.modules.get(module)
    if loaded is not None:
        return getattr(loaded, "__file__", None)
    try:
        spec = importlib.util.find_spec(module)
    except (ImportError, ValueError):
        return None
    return spec.origin if spec is not None and spec.has_location else None


def digest(module: str) -> str | None:
    """sha256 of the module's file, or None for a module without one (a namespace package)."""
    path = path_of(module)
    return hashlib.sha256(Path(path).read_bytes()).hexdigest() if path else None


def identity(name: str) -> dict:
    """What identifies the code of the agent `name` (any spelling), as config.json records it."""
    cls = registry.lookup(name).cls
    out: dict = {"class": f"{cls.__module__}:{cls.__qualname__}",
                 "sources": {module: digest(module) for module in modules(cls)}}
    point = registry.entry_points().get(registry.name_of(cls)) if name not in AGENTS else None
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

