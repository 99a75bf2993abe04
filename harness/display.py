"""The live display both executors show: a bar per group, event lines, lock heartbeats."""

import time
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.text import Text

from harness import lock
from harness.loop import GroupSpec
from harness.loop import Progress as LoopProgress

# Where no live bar can be drawn (output sent to a file, as under nohup), a progress line per
# running group this often: otherwise such a log shows only the evaluations, which on a slow
# machine come a quarter of an hour apart.
PLAIN_EVERY_S = 300.0


class Display:
    """What both executors show while groups train, so that a suite looks the same whether its
    groups run here or on Ray: on a terminal a live bar per group and the total, with event lines
    above them; written to a file or a pipe, where a bar can only be printed cut to a width and
    again at the end, plain lines, each said once. Also the heartbeat of every lock this process holds.
    """

    def __init__(self, groups: list[GroupSpec], console: Console, locked: list[Path]) -> None:
        self.console = console
        self.bar: Progress | None = None
        if console.is_terminal:
            columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                       TextColumn("{task.fields[sps]:>5.0f} steps/s  eval {task.fields[last_eval]}"),
                       TimeRemainingColumn())
            self.bar = Progress(*columns, console=console, refresh_per_second=2)
            self.overall = self.bar.add_task(f"[bold]all {len(groups)} groups",
                                             total=sum(g.config["steps"] for g in groups), sps=0.0, last_eval="")
            self.rows = {g.name: self.bar.add_task(f"{g.name} seeds {','.join(map(str, g.seeds))}",
                                                   total=g.config["steps"], sps=0.0, last_eval="-") for g in groups}
        self.done_steps = {g.name: 0 for g in groups}
        self.totals = {g.name: g.config["steps"] for g in groups}
        self.rates: dict[str, float] = {}  # group -> steps/s the loop last measured
        self.mark: dict[str, tuple[float, int]] = {}  # group -> (time, step) at its last progress line, or first news
        self.last_plain = time.time()
        self.locked = locked
        self.errors: list[str] = []
        self.last_beat = 0.0

    def __enter__(self) -> "Display":
        if self.bar is not None:
            self.bar.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.__exit__(*exc)

    def log(self, text: str | Text) -> None:
        """A line above the bars on a terminal, else a line with the date and time."""
        line = Text(text) if isinstance(text, str) else text
        if self.bar is not None:
            self.bar.console.log(line)
        else:
            self.console.print(Text.assemble(time.strftime("%Y-%m-%d %H:%M:%S "), line), soft_wrap=True)

    def show(self, p: LoopProgress) -> None:
        self.rates[p.group] = p.steps_per_s or 0.0
        self.done_steps[p.group] = p.step
        self.mark.setdefault(p.group, (time.time(), p.step))
        if self.bar is not None:
            self.bar.update(self.rows[p.group], completed=p.step, sps=self.rates.get(p.group, 0.0))
            if p.last_eval is not None:
                self.bar.update(self.rows[p.group], last_eval=f"{p.last_eval:.1f}")
        if p.event:
            self.log(f"{p.group}: {p.event}")

    def fail(self, error: str) -> None:
        self.errors.append(error)
        self.log(Text.assemble(("failed", "red"), f" {error}"))

    def plain_progress(self, now: float) -> list[str]:
        """A line per group under way: its step, its rate since its last such line (evaluations
        included, so that the time left holds them too; not since its start, whose random-action
        steps run many times faster than training) and the time left at that rate."""
        lines = []
        for name, step in self.done_steps.items():
            since, before = self.mark.get(name, (now, step))
            total = self.totals[name]
            if not before < step < total or now <= since:
                continue
            rate = (step - before) / (now - since)
            self.mark[name] = (now, step)
            lines.append(f"{name}: step {step:,} of {total:,}, {rate:.1f} steps/s, "
                         f"about {(total - step) / rate / 60:.0f} min left")
        return lines

    def tick(self) -> None:
        """Refresh the total (or, without bars, every PLAIN_EVERY_S a line per group under way) and,
        every 10 s, the heartbeat of every lock this process holds."""
        now = time.time()
        if self.bar is not None:
            under_way = [name for name, step in self.done_steps.items() if step < self.totals[name]]
            self.bar.update(self.overall, completed=sum(self.done_steps.values()),
                            sps=sum(self.rates.get(name, 0.0) for name in under_way))
        elif now - self.last_plain > PLAIN_EVERY_S:
            self.last_plain = now
            for line in self.plain_progress(now):
                self.log(line)
        if now - self.last_beat > 10:
            for run in self.locked:
                lock.heartbeat(run)
            self.last_beat = now
