"""Suites: TOML files naming agents, tasks, seeds and the settings that override defaults.

    agents = ["sac", "td3"]
    tasks = ["cartpole-swingup"]
    seeds = 5
    [settings]                  # every run
    [task.<task>]               # every agent on one task
    [agent.<agent>]             # one agent on every task
    [agent.<agent>.task.<task>] # one agent on one task

Later layers win; `--steps` and `--set` on the command line win over all of them.
"""

import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from agents import AGENTS
from harness.config import resolve
from harness.env import TASKS
from harness.errors import UserError, unknown

SUITES_DIR = Path(__file__).resolve().parent.parent / "suites"
MAX_SEEDS = 1000  # seeds of one run; each is a lane in memory
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
TOP_KEYS = {"description", "agents", "tasks", "seeds", "settings", "task", "agent"}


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

    def config(self, agent: str, task: str, overrides: dict | None = None) -> dict:
        """The resolved hyperparameters of one (agent, task) of this suite."""
        own = dict(self.agent_settings.get(agent, {}))
        own_tasks = own.pop("task", {})
        layers = [
            (f"{self.path.name} [settings]", self.settings),
            (f"{self.path.name} [task.{task}]", self.task_settings.get(task, {})),
            (f"{self.path.name} [agent.{agent}]", own),
            (f"{self.path.name} [agent.{agent}.task.{task}]", own_tasks.get(task, {})),
            ("the command line", overrides or {}),
        ]
        return resolve(agent, layers)


def available() -> list[str]:
    return sorted(p.stem for p in SUITES_DIR.glob("*.toml"))


def _names(kind: str, names: object, valid: list[str], where: str) -> list[str]:
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise UserError(f"{where}: {kind}s must be a non-empty list of names")
    for n in names:
        if n not in valid:
            raise unknown(kind, n, valid)
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise UserError(f"{where}: {kind}s names {', '.join(twice)} more than once")
    return names


def _table(value: object, where: str) -> dict:
    if not isinstance(value, dict):
        raise UserError(f"{where} must be a table")
    return value


def load(name_or_path: str) -> Suite:
    """Load a suite by name (a file in suites/) or by path, checking every name and key in it."""
    path = Path(name_or_path)
    if not (path.suffix == ".toml" or path.exists()):
        if name_or_path not in available():
            raise unknown("suite", name_or_path, available())
        path = SUITES_DIR / f"{name_or_path}.toml"
    if not path.is_file():
        raise UserError(f"suite file not found: {path}")
    if not NAME.fullmatch(path.stem):
        raise UserError(f"{path.name}: a suite's file name is its results folder's name, so it must be letters, "
                        "digits, '-', '_' or '.' and start with a letter or digit")
    try:
        raw = tomllib.loads(path.read_text())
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
        _names("task", [task], TASKS, f"{path.name} [task]")
        _table(table, f"{path.name} [task.{task}]")
    for agent, table in agent_settings.items():
        _names("agent", [agent], list(AGENTS), f"{path.name} [agent]")
        for task, inner in _table(_table(table, f"{path.name} [agent.{agent}]").get("task", {}),
                                  f"{path.name} [agent.{agent}.task]").items():
            _names("task", [task], TASKS, f"{path.name} [agent.{agent}.task]")
            _table(inner, f"{path.name} [agent.{agent}.task.{task}]")
    suite = Suite(
        name=path.stem,
        path=path,
        agents=_names("agent", raw.get("agents"), list(AGENTS), path.name),
        tasks=_names("task", raw.get("tasks"), TASKS, path.name),
        seeds=seeds,
        description=str(raw.get("description", "")),
        settings=_table(raw.get("settings", {}), f"{path.name} [settings]"),
        task_settings=task_settings,
        agent_settings=agent_settings,
    )
    for agent in suite.agents:
        for task in suite.tasks:
            suite.config(agent, task)
    return suite
