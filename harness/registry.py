"""Which agent a name means. Every part of the harness that takes an agent's name asks here.

A name is one of
- a key of `agents.AGENTS` (sac, sac-fixed, td3, ddpg);
- a name an installed package registers in the `harness.agents` entry point group, e.g. in its
  pyproject.toml: `[project.entry-points."harness.agents"]` then `my-sac = "my_pkg.agent:MySAC"`;
- `module:Class`, a class in a module of your own (the command line also looks for the module
  in its working directory, and for no other module there: `harness.workdir`), or `module.Class`,
  the name its results go under.

Each class has one name, which its results go under and every command shows: a built-in agent's
key; the entry point's name for a class a package registers; else `module.Class` of the module
that defines it, whichever module a spelling names it by (a package may re-export it). `run` and
`record`, which import the class, name it from the class itself (`name_of`); the commands
that read folders so named take a spelling as `reported` says, importing only a class's spelling
the user names. An entry point's name that reads as `module.Class` must be a spelling of the class it
registers (`check_point_name`): else it would share a results folder with that other class.

An agent from outside `agents/` is a class that satisfies `agents.protocol.Agent` and declares
its hyperparameters as a class attribute `PARAMS`, a dict of `agents.params.Param` that holds
`gamma` (evaluations discount with it); the first line of its docstring describes it.
"""

import importlib
import importlib.metadata
import re
import sys

from agents import AGENTS, AgentSpec
from agents.params import Param
from agents.protocol import missing
from harness import store, workdir
from harness.errors import UserError, unknown

ENTRY_POINTS = "harness.agents"
GUIDE = "see docs/agents.md"
DOTTED = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")


def entry_points() -> dict[str, importlib.metadata.EntryPoint]:
    """The installed packages' agents by name, in the order of their names: where several register
    one class, the first is its name."""
    found = importlib.metadata.entry_points(group=ENTRY_POINTS)
    return {ep.name: ep for ep in sorted(found, key=lambda ep: ep.name)}


def names() -> list[str]:
    """The agents known by a plain name: `agents.AGENTS`, then installed packages' (which cannot
    take a name `agents.AGENTS` holds)."""
    return [*AGENTS, *(name for name in entry_points() if name not in AGENTS)]


def class_path(name: str) -> str | None:
    """`module:Class` for a name that spells a class (`module:Class`, or `module.Class` of Python
    names), else None: a built-in's key, an entry point's name or a variant's is none."""
    if ":" in name:
        return name
    module, dot, attr = name.rpartition(".")
    return f"{module}:{attr}" if dot and DOTTED.fullmatch(name) else None


def canonical(name: str) -> str:
    """The one name of the agent `name` spells (see the module's docstring), as far as the name
    tells without importing any code: how `report`, `seeds` and `evaluate` find its folder. It is
    `name_of`'s but for a class named by a module that re-exports it, which only an import tells.
    A name that spells no class is returned as it is, for the caller to find or refuse."""
    points = entry_points()
    if name in AGENTS or name in points:
        return name
    path = class_path(name)
    if path is None:
        return name
    registered = (ep.name for ep in points.values() if ep.name not in AGENTS and f"{ep.module}:{ep.attr}" == path)
    return next(registered, path.replace(":", "."))


def reported(name: str) -> str:
    """The one name of a spelling, for the commands that read folders (`report`, `seeds`, `evaluate`,
    `record`): `canonical`, except that a spelling of a class (`module:Class`, `module.Class`) is
    imported where it can be, since only the class itself tells which module defines it where a
    package re-exports it, or which entry point registers it by another module. A spelling that does
    not import here is taken as `canonical` reads it: the results may come from a machine that had
    the agent's package."""
    if name in AGENTS or name in entry_points() or class_path(name) is None:
        return canonical(name)
    try:
        return name_of(lookup(name).cls)
    except UserError:
        return canonical(name)


def own_path(cls: type) -> str:
    """`module:Class` of the module that defines `cls`, checked to import back to it: a class made
    inside a function or nested in another has no such name, so no name a folder of results holds."""
    module = sys.modules.get(cls.__module__)
    if "." in cls.__qualname__ or getattr(module, cls.__qualname__, None) is not cls:
        raise UserError(f"agent class {cls.__qualname__} of module {cls.__module__} cannot be imported by that "
                        f"name, which its results would go under: define it at the top level of its module; {GUIDE}")
    return f"{cls.__module__}:{cls.__qualname__}"


def name_of(cls: type) -> str:
    """The one name of an outside agent's class, imported: the name of the entry point that
    registers it (by its `module:Class`, or one that loads to this very class, as where a package
    re-exports it), else its `module.Class` (`own_path`). Entry points that fail to load register
    nothing here; naming one says why."""
    path = own_path(cls)
    for point in entry_points().values():
        if point.name not in AGENTS and (f"{point.module}:{point.attr}" == path or loaded(point) is cls):
            check_point_name(point, cls)
            return point.name
    return path.replace(":", ".")


def loaded(point: importlib.metadata.EntryPoint) -> object:
    """What an entry point loads, or None: one that fails to load cannot be the class at hand."""
    try:
        return point.load()
    except Exception:  # a package's own code runs here: whatever it raises, it registers no class
        return None


def check_point_name(point: importlib.metadata.EntryPoint, cls: type) -> None:
    """Refuse an entry point whose name reads as `module.Class` of a class other than `cls`, the one
    it registers: that class's results would go under the same name. Refused, not renamed, so that
    a folder is never named by a name nobody typed; one that cannot be a module.Class never collides."""
    spellings = (own_path(cls).replace(":", "."), f"{point.module}.{point.attr}")
    if class_path(point.name) is None or point.name in spellings:
        return
    package = f" of package {point.dist.name}" if point.dist is not None else ""
    raise UserError(f"agent {point.name!r}: the entry point{package} registers {point.module}:{point.attr}, but its "
                    f"name reads as the class {class_path(point.name)}, whose results would go under the same name; "
                    f"register it under a name that is no module.Class, e.g. with a '-'; {GUIDE}")


def check_name(name: str) -> None:
    """Refuse in one line, before any import, a name that can spell no agent: no built-in's, no
    entry point's, no `module:Class` (which may then still not import)."""
    if name in AGENTS or name in entry_points():
        return
    path = class_path(name)
    if path is None:
        raise unknown("agent", name, names())
    module, _, attr = path.partition(":")
    if not module or not attr:
        raise UserError(f"agent {name!r}: name an outside agent as module:Class, e.g. my_agent:MySAC")


def lookup(name: str) -> AgentSpec:
    """The agent `name` means, or a UserError that says in one line why there is none."""
    if name in AGENTS:
        return AGENTS[name]
    points = entry_points()
    if name in points:
        try:
            found = points[name].load()
        except Exception as e:
            raise UserError(f"agent {name!r}: cannot load its entry point {points[name].value}: {why(e)}") from None
        spec = outside(name, found)
        check_point_name(points[name], spec.cls)
        return spec
    check_name(name)
    module, _, attr = str(class_path(name)).partition(":")
    workdir.name(module)
    try:
        imported = importlib.import_module(module)
    except Exception as e:  # the module's own code runs here: any error, a SyntaxError or what it raises
        # `a.b` is also how a variant or a mistyped agent reads: where no module a exists, it is no class.
        if ":" not in name and isinstance(e, ModuleNotFoundError) and f"{module}.".startswith(f"{e.name}."):
            raise unknown("agent", name, names()) from None
        raise UserError(f"agent {name!r}: cannot import {module}: {why(e)}{workdir.shadowed(module)}") from None
    if not hasattr(imported, attr):
        raise UserError(f"agent {name!r}: module {module} has no {attr!r}{workdir.shadowed(module)}")
    return outside(name, getattr(imported, attr))


def why(error: Exception) -> str:
    """An import's error in one line: an ImportError says what is missing itself, others need their kind."""
    text = str(error) if isinstance(error, ImportError) else f"{type(error).__name__}: {error}"
    return text.splitlines()[0] if text else type(error).__name__


def outside(name: str, cls: object) -> AgentSpec:
    """The spec of an agent class from outside `agents/`, checked against the interface."""
    if not isinstance(cls, type):
        raise UserError(f"agent {name!r} is a {type(cls).__name__}, not a class; {GUIDE}")
    # A built-in agent's hyperparameters are its spec's, not its class's: one class may be several agents.
    built_in = [key for key, spec in AGENTS.items() if spec.cls is cls]
    if built_in:
        raise UserError(f"agent {name!r} is the class of the built-in agent{'s' if len(built_in) > 1 else ''} "
                        f"{', '.join(built_in)}: name {'one of them' if len(built_in) > 1 else 'it'}")
    lacks = missing(cls)
    if lacks:
        raise UserError(f"agent {name!r} lacks {', '.join(lacks)} of the agent interface; {GUIDE}")
    params = getattr(cls, "PARAMS", None)
    if params is None:
        raise UserError(f"agent {name!r} declares no hyperparameters: give it PARAMS, a dict of "
                        f"agents.params.Param; {GUIDE}")
    if not isinstance(params, dict) or not all(isinstance(k, str) and isinstance(p, Param) for k, p in params.items()):
        raise UserError(f"agent {name!r}: PARAMS must be a dict of agents.params.Param by key; {GUIDE}")
    if "gamma" not in params:
        raise UserError(f"agent {name!r}: PARAMS must hold gamma, the discount evaluations use; {GUIDE}")
    own = [column for column, _ in store.TRAIN_HEAD + store.TRAIN_TAIL if column in cls.train_metrics]
    if own:
        raise UserError(f"agent {name!r}: train_metrics names {', '.join(own)}, which train.parquet keeps of every "
                        f"episode itself; give the metric another name; {GUIDE}")
    description = (cls.__doc__ or "").strip().split("\n")[0] or name
    return AgentSpec(cls, params, description)
