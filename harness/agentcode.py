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
import importlib.machinery
import importlib.util
import sys
import sysconfig
from pathlib import Path

from agents import AGENTS
from harness import registry, workdir
from harness.untrusted import shown

# Code a version stands for, never hashed: Python's own (known by where its files lie, so that a
# helper named like one of its modules is still the user's), and torch's.
NOT_HASHED = frozenset({"builtins", "__main__", "torch"})
PYTHON_OWN = frozenset(Path(sysconfig.get_paths()[key]).resolve() for key in ("stdlib", "platstdlib"))
INSTALLED = frozenset({"site-packages", "dist-packages"})  # the folders pip installs what a version names into
# The harness's own packages, which the git commit says: an import is never followed into them
# from another package (the agents' modules a class subclasses are hashed as its bases').
COMMITTED = frozenset({"agents", "harness"})


def top(module: str) -> str:
    return module.partition(".")[0]


def modules(cls: type) -> list[str]:
    """The modules `cls` is made of: those of the class and of its bases, then, in each such
    module's own package, every module its source imports (so that `from mypkg.consts import SCALE`
    and an import inside a function count), and so on (agents.sac's agents.nets and agents.params);
    and the packages that hold them, whose `__init__` runs first, and what those import, but for
    `agents`. Never `NOT_HASHED`'s or Python's own. Out of its package, the imports its source
    spells of files outside site-packages (`unversioned`); one of another installed package is that
    package's version's to say.

    Every file is found where an import would find it, without running any code, and from the
    source alone: whether a function has run yet changes nothing, so the hash is the same whenever
    it is taken."""
    found: list[str] = []
    todo = [c.__module__ for c in cls.__mro__]
    while todo:
        name = todo.pop()
        path = path_of(name)
        if name in found or top(name) in NOT_HASHED or path is None or python_own(path):
            continue
        found.append(name)
        spelled = imports(name, path)
        todo += [u for u in spelled if top(u) != top(name) and unversioned(u)]
        todo += [u for u in spelled if top(u) == top(name)]
        if top(name) not in COMMITTED:  # a package's __init__ runs first, and may change what its modules do
            todo += parents(name)
    # agents/__init__.py imports every built-in agent: its own imports are not an agent's code.
    packages = {p for name in found for p in parents(name)}
    return sorted(set(found) | {p for p in packages if path_of(p) is not None})


def parents(module: str) -> list[str]:
    """The packages above `module`: 'a.b.c' -> ['a', 'a.b']."""
    return [".".join(module.split(".")[:i]) for i in range(1, module.count(".") + 1)]


def installed(path: str) -> bool:
    """Whether the file lies in a site-packages folder, resolved: a package linked into one from its
    source is the source's."""
    return bool(INSTALLED & set(Path(path).resolve().parts))


def python_own(path: str) -> bool:
    resolved = Path(path).resolve()
    return any(resolved.is_relative_to(folder) for folder in PYTHON_OWN) and not installed(path)


def unversioned(module: str) -> bool:
    """Whether `module`'s file lies outside every site-packages folder (a helper beside the agent's,
    a package installed in editable mode), and is not one of the harness's own (`COMMITTED`)."""
    path = path_of(module)
    return top(module) not in COMMITTED and path is not None and not installed(path)


def imports(name: str, path: str) -> list[str]:
    """The modules the source of module `name`, at `path`, imports, and `package.name` for each name
    a `from package import name` takes (a submodule, where it is one), relative imports resolved."""
    try:
        tree = ast.parse(Path(path).read_bytes())
    except (OSError, SyntaxError, ValueError):
        return []
    package = name if Path(path).name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [alias.name for alias in node.names]
        elif isinstance(node, ast.Call) and literal_import(node):
            out.append(node.args[0].value)
        elif isinstance(node, ast.ImportFrom):
            try:
                base = importlib.util.resolve_name("." * node.level + (node.module or ""), package)
            except (ImportError, ValueError):
                continue
            out += [base, *(f"{base}.{alias.name}" for alias in node.names)]
    return out


def literal_import(call: ast.Call) -> bool:
    """Whether `call` is `importlib.import_module("name")` or `__import__("name")` of a name spelled out."""
    func = call.func
    called = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else None
    return (called in ("import_module", "__import__") and bool(call.args) and isinstance(call.args[0], ast.Constant)
            and isinstance(call.args[0].value, str) and not call.args[0].value.startswith("."))


def stored(module: object, attribute: str) -> object:
    """A loaded module's attribute as stored, running no code: a lazily loaded module, a module's
    `__getattr__` or an object in its place would run some on getattr."""
    try:
        return object.__getattribute__(module, "__dict__").get(attribute)
    except Exception:
        return None


def path_of(module: str) -> str | None:
    """The file of a module: the one it was loaded from, else the one an import would load. None
    for a `from x import name` whose name is no module, a namespace package, a module in a zip."""
    loaded = sys.modules.get(module)
    if loaded is not None:
        path = stored(loaded, "__file__")
    else:
        spec = find(module)
        path = spec.origin if spec is not None and spec.has_location else None
    return path if isinstance(path, str) and Path(path).is_file() else None


def find(module: str) -> importlib.machinery.ModuleSpec | None:
    """The spec an import of `module` would use, found without importing anything:
    `importlib.util.find_spec` would run the `__init__` of each package above it."""
    parent = module.rpartition(".")[0]
    try:
        if not parent:  # a top-level name only asks the finders, and the working directory searched
            searched = workdir.searched()  # whether or not the user has named it yet
            return importlib.util.find_spec(module) or (
                importlib.machinery.PathFinder.find_spec(module, [searched[0]]) if searched else None)
        loaded = sys.modules.get(parent)
        above = stored(loaded, "__path__") if loaded is not None else getattr(
            find(parent), "submodule_search_locations", None)
        return importlib.machinery.PathFinder.find_spec(module, list(above)) if above else None
    except Exception:  # a finder is other people's code: what it cannot find is no module here
        return None


def digest(module: str) -> str | None:
    """sha256 of the module's file, or None for a module without one (a namespace package)."""
    path = path_of(module)
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest() if path else None
    except OSError:  # a file this user cannot read: its module has no source to hash
        return None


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

