"""What every section of a report reads, gathered once: the merged runs and their rows, the seeds'
scores, the published numbers, each task's normalisation, the pairs compared, the figures' style and the report's options;
and where a section writes its figures and tables."""

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
from matplotlib.figure import Figure

from harness import reference
from harness.errors import UserError
from harness.report.builtin import ordered
from harness.report.labels import labels
from harness.report.merge import Arms, Sweep, published_for_arms, sweeps
from harness.report.normalisation import Normalisation, normalisation
from harness.report.protocol import shared_protocol
from harness.report.scores import done_only, seed_scores
from harness.report.style import Style, palette, save


@dataclass
class Context:
    """`scores` are every seed's scores, partial runs' included (the curves); `final` those of done
    runs only (the tables); `refs` the published numbers held against our tasks (`reference.for_tasks`),
    `norm` every task's anchors for the aggregates. `tables` collects each section's tables by name, written when all are in."""
    folder: Path
    directories: list[Path]
    runs: pd.DataFrame
    evals: pd.DataFrame
    train: pd.DataFrame
    values: pd.DataFrame
    renamed: Arms
    sweeps: dict[Sweep, dict[str, float]]
    refs: pd.DataFrame
    scores: pd.DataFrame
    final: pd.DataFrame
    norm: Normalisation
    pairs: list[tuple[str, str]]
    style: Style
    per_seed: bool
    seed: int
    reps: int
    plot_train: list[str] = field(default_factory=list)  # train.parquet columns to draw (`train_columns`)
    tables: dict[str, pd.DataFrame] = field(default_factory=dict)

    def figure(self, fig: Figure, name: str) -> str:
        """Save `fig` as figures/name.png and .svg; returns the PNG's path relative to report.md."""
        return save(fig, self.folder / "figures", name)


# The agent the others are compared with where `--baseline` names none, when a report has it: the
# committed reports compare against it.
BASELINE = "sac"


def comparisons(agents: Iterable[str], renamed: Arms, baseline: str | None = None,
                named: list[tuple[str, str]] | None = None) -> list[tuple[str, str]]:
    """The pairs the probability of improvement compares. `named` pairs where given, exactly those;
    otherwise `baseline` (default `BASELINE` where present) against every other agent, and the arms an
    agent was split into by configuration (see `merge.arms`) against each other, each pair once."""
    if named:
        return list(named)
    names = ordered(agents)
    base = baseline or (BASELINE if BASELINE in names else None)
    pairs = [(base, other) for other in names if other != base] if base in names else []
    for _, members in renamed.values():
        present = [a for a in members if a in names]
        pairs += [(a, b) for i, a in enumerate(present) for b in present[i + 1:] if (a, b) not in pairs]
    return pairs


def check_comparisons(agents: Iterable[str], baseline: str | None, named: list[tuple[str, str]] | None) -> None:
    """A UserError where `--baseline` or a `--pair` names an agent the report does not hold (`agents`,
    named as the report names them, arms included), a pair of one agent with itself, or a pair twice."""
    present = ordered(agents)
    wanted = ([("--baseline", baseline)] if baseline else []) + [
        (f"--pair {a}:{b}", name) for a, b in named or [] for name in (a, b)]
    for option, name in wanted:
        if name not in present:
            raise UserError(f"{option}: no agent {name} in this report (agents: {', '.join(present)})")
    for a, b in named or []:
        if a == b:
            raise UserError(f"--pair {a}:{b} compares an agent with itself")
    if named and len(set(named)) != len(named):
        twice = next(p for p in named if named.count(p) > 1)
        raise UserError(f"--pair {twice[0]}:{twice[1]} is given more than once")


def context(folder: Path, directories: list[Path], runs: pd.DataFrame, rows: dict[str, pd.DataFrame],
            renamed: Arms, band: str, per_seed: bool, seed: int, reps: int, ylim: str, baseline: str | None = None,
            named: list[tuple[str, str]] | None = None, plot_train: list[str] | None = None) -> Context:
    """The context of merged runs (`merge.merge`) for a report written into `folder`; `baseline` and
    `named` pairs as `comparisons` takes them."""
    swept = sweeps(runs)
    scores = seed_scores(rows["evals"])
    final = done_only(scores, runs)
    return Context(folder, directories, runs, rows["evals"], rows["train"], rows["values"], renamed, swept,
                   published_for_arms(reference.for_tasks(reference.load(), runs["task"]), renamed), scores, final,
                   normalisation(runs),
                   comparisons(final["agent"].unique(), renamed, baseline, named),
                   Style(palette(runs["agent"], swept), band, ylim, shared_protocol(runs), labels(runs),
                         baseline or (BASELINE if BASELINE in set(runs["agent"]) else None)),
                   per_seed, seed, reps, plot_train or [])
