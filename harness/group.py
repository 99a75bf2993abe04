"""A run group: the S seeds of one (agent, task) that the training loop trains together, and what
the loop tells the scheduler about it."""

from dataclasses import dataclass, field
from pathlib import Path

from agents import AgentSpec
from harness import registry, store


@dataclass
class GroupSpec:
    suite: str
    agent: str
    task: str
    seeds: list[int]
    config: dict
    root: Path
    device: str = "cpu"
    base: str = ""  # the agent a suite's variant is ("": `agent` itself)
    overrides: dict = field(default_factory=dict)  # the variant's own settings

    @property
    def agent_spec(self) -> AgentSpec:
        return registry.lookup(self.base or self.agent)

    @property
    def name(self) -> str:
        return f"{self.agent}/{self.task}"

    def run_dir(self, seed: int) -> Path:
        return store.run_dir(self.root, self.suite, self.agent, self.task, seed)

    @property
    def checkpoint_path(self) -> Path:
        return store.checkpoint_dir(self.root, self.suite, self.agent, self.task, self.seeds)


@dataclass
class Progress:
    """What the loop tells the scheduler, about once a second and at every event."""

    group: str
    step: int
    total: int
    steps_per_s: float | None  # over the last second the loop measured; None before its first
    last_eval: float | None = None
    event: str | None = None
