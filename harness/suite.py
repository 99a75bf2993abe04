"""Suites: TOML files naming agents, tasks, seeds and the settings that override defaults.

    agents = ["sac", "td3"]     # or an agent of your own: "my_module:MyAgent" (docs/agents.md)
    tasks = ["cartpole-swingup"]
    seeds = 5
    [settings]                  # every run
    [task.<task>]               # every agent on one task
    [agent.<agent>]             # one agent on every task
    [agent.<agent>.task.<task>] # one agent on one task
    [variant.<name>]            # an agent of its own: base = "<agent>" plus overrides
    [sweep.<name>]              # base = "<agent>" plus a list of values per key: one variant
                                # per value, a grid where several keys are given

A variant (and each member of a sweep) is one more agent of the suite: it runs with the suite's
agents, `--agents` names it, and its results go under its name. A sweep member's name is its
base and its values, e.g. `sac-fixed.alpha-0.01` (`.lr-0.001` added per further key). Layers,
later winning: [settings], [task.*], the variant's overrides, [agent.*], [agent.*.task.*], then
`--steps` and `--set` on the command line.

An agent is named by any of its spellings and runs under its one name, which the class it imports
gives (`spelled`): a class that no package registers, named `module:Class` or `module.Class` of
whichever module holds it, is a variant without overrides of the class by the `module:Class` of
the module that defines it, named `module.Class`: a results folder or a recording's entity path
cannot hold ':'.
"""

import itertools
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from harness import registry, untrusted
from harness.config import resolve
from harness.env import check_task
from harness.errors import UserError, unknown
from harness.store import NAME

SUITES_DIR = Path(__file__).resolve().parent.parent / "suites"
MAX_SEEDS = 1000  # seeds of one run; each is a lane in memory
MAX_VARIANTS = 1000  # variants and sweep members of a suite: each is checked as it loads, a grid multiplies
TOP_KEYS = {"description", "agents", "tasks", "seeds", "settings", "task", "agent", "variant", "sweep"}


@dataclass(frozen=True)
class Variant:
    """An agent with some of its keys set otherwise."""

    base: str  # an agent's name, as `registry.lookup` takes it
    overrides: dict


@dataclass
class Suite:
    name: str
    path: Path
    agents: list[str]
    tasks: list[str]
    seeds: int
    description: str = ""
    settings: dict = field(default_factory=dict)
    task_settings: dict = field(default_factory=dict)
    agent_settings: dict = field(default_factory=dict)
    variants: dict[str, Variant] = field(default_factory=dict)
    sweeps: dict[str, list[str]] = field(default_factory=dict)  # sweep name -> its members' names

    def base(self, agent: str) -> str:
        """The agent an agent of this suite is built as (itself, or a variant's base)."""
        return self.variants[agent].base if agent in self.variants else agent

    def adopt(self, agent: str) -> str:
        """The name `agent` runs under in this suite; a `module:Class` joins its variants."""
        return _adopt(agent, self.variants)

    def overrides(self, agent: str) -> dict:
        return dict(self.variants[agent].overrides) if agent in self.variants else {}

    def config(self, agent: str, task: str, overrides: dict | None = None) -> dict:
        """The resolved hyperparameters of one (agent, task) of this suite."""
        own = dict(self.agent_settings.get(agent, {}))
        own_tasks = own.pop("task", {})
        kind = "sweep" if any(agent in members for members in self.sweeps.values()) else "variant"
        layers = [
            (f"{self.path.name} [settings]", self.settings),
            (f"{self.path.name} [task.{task}]", self.task_settings.get(task, {})),
            (f"{self.path.name} [{kind}] {agent}", self.overrides(agent)),
            (f"{self.path.name} [agent.{agent}]", own),
            (f"{self.path.name} [agent.{agent}.task.{task}]", own_tasks.get(task, {})),
            ("the command line", overrides or {}),
        ]
        return resolve(self.base(agent), layers)


def spelled(agent: str) -> tuple[str, str]:
    """(the name an agent's results go under, the name to build it by) for any spelling of it, from
    the class it imports (`registry.name_of`): a class that no package registers is built by the
    `module:Class` of the module that defines it, so that every spelling is one agent."""
    if agent in registry.names():
        return agent, agent
    cls = registry.lookup(agent).cls
    name, path = registry.name_of(cls), registry.own_path(cls)
    return name, path if name == path.replace(":", ".") else name


def _adopt(agent: str, variants: dict[str, Variant]) -> str:
    if agent in variants or registry.class_path(agent) is None:
        return agent
    name, base = spelled(agent)
    if base != name:
        variants.setdefault(name, Variant(base, {}))
    return name


def available() -> list[str]:
    return sorted(p.stem for p in SUITES_DIR.glob("*.toml"))


def _names(kind: str, names: object, valid: list[str] | None, where: str) -> list[str]:
    """`names` where it is a list of names, each once and in `valid` (tasks, None: each one
    `env.check_task` knows); an error names `where`, the file and table the names are read from."""
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise UserError(f"{where}: {kind}s must be a non-empty list of names")
    for n in names:
        if valid is None:
            try:
                check_task(n)
            except UserError as e:
                raise UserError(f"{where}: {e}") from None
        elif n not in valid:
            raise unknown(f"{kind} in {where}:", n, valid)
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise UserError(f"{where}: {kind}s names {', '.join(twice)} more than once")
    return names


def _table(value: object, where: str) -> dict:
    if not isinstance(value, dict):
        raise UserError(f"{where} must be a table")
    return value


def value_name(value: object) -> str:
    """A swept value as it reads in a folder name: 0.01, 1e-05, true, 256."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _variants(raw: dict, where: str) -> tuple[dict[str, Variant], dict[str, list[str]]]:
    """The suite's [variant.*] and [sweep.*] tables, as variants by name and sweeps' member names."""
    variants: dict[str, Variant] = {}
    known = registry.names()

    def based(base: object, table: str) -> tuple[str, str]:
        """`spelled` of a table's base."""
        if not isinstance(base, str):
            raise UserError(f"{where} {table}: base must name an agent, e.g. base = \"sac-fixed\"")
        if registry.class_path(base) is None and base not in known:
            raise unknown(f"base agent in {where} {table}:", base, known)
        return spelled(base)

    def add(name: str, base: str, overrides: dict, table: str) -> None:
        if not NAME.fullmatch(name) or "=" in name:
            raise UserError(f"{where} {table}: the name {name!r} must be letters, digits, '-', '_' or '.' "
                            "(it names the results folder)")
        if name in known or name in variants:
            raise UserError(f"{where} {table}: {name!r} is already an agent of this suite")
        variants[name] = Variant(base, overrides)

    for name, table in _table(raw.get("variant", {}), f"{where} [variant]").items():
        table = dict(_table(table, f"{where} [variant.{name}]"))
        add(name, based(table.pop("base", None), f"[variant.{name}]")[1], table, f"[variant.{name}]")
    sweeps = {}
    for name, table in _table(raw.get("sweep", {}), f"{where} [sweep]").items():
        table = dict(_table(table, f"{where} [sweep.{name}]"))
        named, base = based(table.pop("base", None), f"[sweep.{name}]")
        if not table:
            raise UserError(f"{where} [sweep.{name}]: give at least one key with a list of values to sweep")
        for key, values in table.items():
            if not isinstance(values, list) or not values:
                raise UserError(f"{where} [sweep.{name}]: {key} must be a non-empty list of values, got {values!r}")
            if len(set(map(repr, values))) != len(values):
                raise UserError(f"{where} [sweep.{name}]: {key} lists a value twice")
        grid = math.prod(len(values) for values in table.values())
        if len(variants) + grid > MAX_VARIANTS:
            sizes = " × ".join(f"{len(values):,} {key}" for key, values in table.items())
            before = f", beside {len(variants):,} defined before it" if variants else ""
            raise UserError(f"{where} [sweep.{name}]: a grid of {grid:,} members ({sizes}){before}; a suite holds "
                            f"at most {MAX_VARIANTS:,} variants and sweep members")
        sweeps[name] = []
        for combo in itertools.product(*([(k, v) for v in vs] for k, vs in table.items())):
            member = named + "".join(f".{k}-{value_name(v)}" for k, v in combo)
            add(member, base, dict(combo), f"[sweep.{name}]")
            sweeps[name].append(member)
    return variants, sweeps


def _agents(names: object, variants: dict[str, Variant], where: str) -> list[str]:
    """The suite's `agents`, then every variant not named there: a defined variant always runs."""
    if isinstance(names, list):
        names = [_adopt(n, variants) if isinstance(n, str) else n for n in names]
    listed = [] if names is None and variants else _names("agent", names, [*registry.names(), *variants], where)
    return listed + [v for v in variants if v not in listed]


def load(name_or_path: str) -> Suite:
    """Load a suite by name (a file in suites/) or by path, checking every name and key in it. Only a
    file is taken for a path: a suite's results folder is named after it (`results/dmc5`), so a
    name must not be shadowed by a folder of that name where the command runs."""
    path = Path(name_or_path)
    if not (path.suffix == ".toml" or path.is_file()):
        if name_or_path not in available():
            raise unknown("suite", name_or_path, available())
        path = SUITES_DIR / f"{name_or_path}.toml"
    if not path.is_file():
        raise UserError(f"suite file not found: {path}")
    if not NAME.fullmatch(path.stem):
        raise UserError(f"{path.name}: a suite's file name is its results folder's name, so it must be letters, "
                        "digits, '-', '_' or '.' and start with a letter or digit")
    try:
        raw = untrusted.load_toml(path)
    except untrusted.Refused as e:
        raise UserError(str(e)) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise UserError(f"{path}: not valid TOML: {e}") from None
    for key in raw:
        if key not in TOP_KEYS:
            raise unknown(f"top-level key in {path.name}:", key, sorted(TOP_KEYS))
    seeds = raw.get("seeds", 1)
    if not isinstance(seeds, int) or isinstance(seeds, bool) or not 1 <= seeds <= MAX_SEEDS:
        raise UserError(f"{path.name}: seeds must be an integer in 1..{MAX_SEEDS}, got {seeds!r}")
    task_settings = _table(raw.get("task", {}), f"{path.name} [task]")
    agent_settings = _table(raw.get("agent", {}), f"{path.name} [agent]")
    for task, table in task_settings.items():
        _names("task", [task], None, f"{path.name} [task]")
        _table(table, f"{path.name} [task.{task}]")
    variants, sweeps = _variants(raw, path.name)
    agents = _agents(raw.get("agents"), variants, path.name)
    for agent, table in agent_settings.items():
        _names("agent", [agent], [*registry.names(), *variants], f"{path.name} [agent]")
        for task, inner in _table(_table(table, f"{path.name} [agent.{agent}]").get("task", {}),
                                  f"{path.name} [agent.{agent}.task]").items():
            _names("task", [task], None, f"{path.name} [agent.{agent}.task]")
            _table(inner, f"{path.name} [agent.{agent}.task.{task}]")
    suite = Suite(
        name=path.stem,
        path=path,
        agents=agents,
        tasks=_names("task", raw.get("tasks"), None, path.name),
        seeds=seeds,
        description=str(raw.get("description", "")),
        settings=_table(raw.get("settings", {}), f"{path.name} [settings]"),
        task_settings=task_settings,
        agent_settings=agent_settings,
        variants=variants,
        sweeps=sweeps,
    )
    for agent in suite.agents:
        for task in suite.tasks:
            suite.config(agent, task)
    return suite
