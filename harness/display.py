"""The live display both executors show: a bar per group, event lines, lock heartbeats."""

import time
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from harness import lock
from harness.loop import GroupSpec
from harness.loop import Progress as LoopProgress


class Display:
    """The live display of both executors: a bar per group, event lines, lock heartbeats.

    One place for it, so a suite looks the same whether its groups run here or on Ray.
    """

    def __init__(self, groups: list[GroupSpec], console: Console, locked: list[Path]) -> None:
        columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                   TextColumn("{task.fields[sps]:>5.0f} steps/s  eval {task.fields[last_eval]}"),
                   TimeRemainingColumn())
        self.bar = Progress(*columns, console=console, refresh_per_second=2)
        self.overall = self.bar.add_task(f"[bold]all {len(groups)} groups",
                                         total=sum(g.config["steps"] for g in groups), sps=0.0, last_eval="")
        self.rows = {g.name: self.bar.add_task(f"{g.name} seeds {','.join(map(str, g.seeds))}",
                                               total=g.config["steps"], sps=0.0, last_eval="-") for g in groups}
        self.done_steps = {g.name: 0 for g in groups}
        self.locked = locked
        self.errors: list[str] = []
        self.last_beat = 0.0

    def __enter__(self) -> "Display":
        self.bar.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self.bar.__exit__(*exc)

    def log(self, text: str) -> None:
        self.bar.console.log(text)

    def show(self, p: LoopProgress) -> None:
        self.bar.update(self.rows[p.group], completed=p.step, sps=p.steps_per_s)
        if p.last_eval is not None:
            self.bar.update(self.rows[p.group], last_eval=f"{p.last_eval:.1f}")
        self.done_steps[p.group] = p.step
        if p.event:
            self.log(f"{p.group}: {p.event}")

    def fail(self, error: str) -> None:
        self.errors.append(error)
        self.log(f"[red]failed[/red] {error}")

    def tick(self) -> None:
        """Refresh the total and, every 10 s, the heartbeat of every lock this process holds."""
        self.bar.update(self.overall, completed=sum(self.done_steps.values()))
        if time.time() - self.last_beat > 10:
            for run in self.locked:
                lock.heartbeat(run)
            self.last_beat = time.time()
