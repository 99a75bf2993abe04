"""The working directory as a place to import an outside agent's or environment's module from, for
the modules of the agents and tasks the user names and no other; and which modules those are, so
that a task a results folder names imports nothing (`named`).

`python -m` would put the folder on `sys.path`, where every import of every package looks: a
`pytz.py` there would run the moment pandas tries its optional pytz. Here a finder last on
`sys.meta_path` answers only for the top-level names it was given, so an installed module always
wins and no other name ever finds a file of the folder. Worker processes search as their parent
does: they get `searched()` and pass it to `search`.
"""

import importlib.abc
import importlib.machinery
import os
import sys
from collections.abc import Iterable
from importlib.machinery import ModuleSpec


class NamedModules(importlib.abc.MetaPathFinder):
    """Finds the top-level modules `names`, and only those, in `folder`."""

    def __init__(self, folder: str) -> None:
        self.folder = folder
        self.names: set[str] = set()

    def find_spec(self, fullname: str, path: object = None, target: object = None) -> ModuleSpec | None:
        if path is not None or fullname not in self.names:  # a submodule: its package's own path finds it
            return None
        return importlib.machinery.PathFinder.find_spec(fullname, [self.folder])


def search(folder: str, names: Iterable[str] = ()) -> None:
    """From now on, look in `folder` for the top-level modules `names` and for those `name` adds."""
    finder = _finder()
    if finder is None or finder.folder != folder:
        if finder is not None:
            sys.meta_path.remove(finder)
        finder = NamedModules(folder)
        sys.meta_path.append(finder)
    finder.names.update(names)


def name(module: str) -> None:
    """Let the top-level package of `module`, which the user named, be found in the folder searched,
    where one is (`search`); elsewhere, nothing."""
    finder, top = _finder(), module.partition(".")[0]
    if finder is not None and top:
        finder.names.add(top)


def named(module: str) -> bool:
    """Whether the user named the top-level package of `module` (`name`), where a command line
    searches (`search`); without one, a Python caller chose it. A results folder names modules too
    (a task `gym:<module>:<id>` in its config.json): those are never imported unless named."""
    finder = _finder()
    return finder is None or module.partition(".")[0] in finder.names


def shadowed(module: str) -> str:
    """Where the folder searched holds a file of the top-level module of `module` but another module of
    that name was imported (an installed or standard one always wins): a clause saying which file was
    imported and why, for the error an agent's name then meets; else ''."""
    finder, top = _finder(), module.partition(".")[0]
    imported = sys.modules.get(top)
    if finder is None or imported is None:
        return ""
    own = importlib.machinery.PathFinder.find_spec(top, [finder.folder])
    found = getattr(imported, "__file__", None)
    if own is None or own.origin is None or (found is not None and os.path.samefile(found, own.origin)):
        return ""
    kind = "the standard library's" if top in sys.stdlib_module_names else "an installed"
    return (f"; the {top} imported is {kind}, {found or 'built into Python'}, not {own.origin} of the working "
            f"directory: an installed or standard module comes first, so give your file another name")


def searched() -> tuple[str, list[str]] | None:
    """The folder searched and the names looked for there, for a worker process; None where none is."""
    finder = _finder()
    return None if finder is None else (finder.folder, sorted(finder.names))


def _finder() -> NamedModules | None:
    return next((f for f in sys.meta_path if isinstance(f, NamedModules)), None)


def spawn_safely() -> None:
    """Start every later spawned process without its working directory on `sys.path`: a spawned process
    starts as `python -c`, which puts it first until its parent's path replaces it, and a
    `multiprocessing.py` there would run. Call before the first one starts (a queue's resource tracker)."""
    os.environ["PYTHONSAFEPATH"] = "1"
