"""Which agent a name means. Every part of the harness that takes an agent's name asks here.

A name is one of
- a key of `agents.AGENTS` (sac, sac-fixed, td3, ddpg);
- a name an installed package registers in the `harness.agents` entry point group, e.g. in its
  pyproject.toml: `[project.entry-points."harness.agents"]` then `my-sac = "my_pkg.agent:MySAC"`;
- `module:Class`, a class in a module of your own (the command line also looks for the module
  in its working directory, and for no other module there: `harness.workdir`), or `module.Class`,
  the name its results go under.

Each class has one name, `canonical`, which its results go under and every command shows: a
built-in agent's key; the entry point's name for a class a package registers (matched by the
`module:Class` the entry point gives); else `module.Class`. Every command takes any spelling.

An agent from outside `agents/` is a class that satisfies `agents.protocol.Agent` and declares
its hyperparameters as a class attribute `PARAMS`, a dict of `agents.params.Param` that holds
`gamma` (evaluations discount with it); the first line of its docstring describes it.
"""

import importlib
import importlib.metadata
import re

from agents import AGENTS, AgentSpec
from agents.params import Param
from agents.protocol import missing
from harness import store, workdir
from harness.errors import UserError, unknown

ENTRY_POINTS = "harness.agents"
GUIDE = "see docs/agents.md"
DOTTED = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")


def entry_points() -> dict[str, importlib.metadata.EntryPoint]:
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=ENTRY_POINTS)}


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
    """The one name of the agent `name` spells (see the module's docstring), without importing any
    code: what a results folder, a report and `harness list` call it. A name that spells no class is
    returned as it is, for the caller to find or refuse."""
    points = entry_points()
    if name in AGENTS or name in points:
        return name
    path = class_path(name)
    if path is None:
        return name
    registered = (ep.name for ep in points.values() if ep.name not in AGENTS and f"{ep.module}:{ep.attr}" == path)
    return next(registered, path.replace(":", "."))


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
        return outside(name, found)
    path = class_path(name)
    if path is None:
        raise unknown("agent", name, names())
    module, _, attr = path.partition(":")
    if not module or not attr:
        raise UserError(f"agent {name!r}: name an outside agent as module:Class, e.g. my_agent:MySAC")
    workdir.name(module)
    try:
        imported = importlib.import_module(module)
    except Exception as e:  # the module's own code runs here: any error, a SyntaxError or what it raises
        # `a.b` is also how a variant or a mistyped agent reads: where no module a exists, it is no class.
        if ":" not in name and isinstance(e, ModuleNotFoundError) and f"{module}.".startswith(f"{e.name}."):
            raise unknown("agent", name, names()) from None
        raise UserError(f"agent {name!r}: cannot import {module}: {why(e)}") from None
    if not hasattr(imported, attr):
        raise UserError(f"agent {name!r}: module {module} has no {attr!r}")
    return outside(name, getattr(imported, attr))


def why(error: Exception) -> str:
    """An import's error in one line: an ImportError says what is missing itself, others need their kind."""
    text = str(error) if isinstance(error, ImportError) else f"{type(error).__name__}: {error}"
    return text.splitlines()[0] if text else type(error).__name__


def outside(name: str, cls: object) -> AgentSpec:
    """The spec of an agent class from outside `agents/`, checked against the interface."""
    if not isinstance(cls, type):
        raise UserError(f"agent {name!r} is a {type(cls).__name__}, not a class; {GUIDE}")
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
