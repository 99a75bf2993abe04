"""What every section of a report reads, gathered once: the merged runs and their rows, the seeds'
scores, the published numbers, the pairs compared, the figures' style and the report's options;
and where a section writes its figures and tables."""

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
from matplotlib.figure import Figure

from harness import reference
from harness.report.builtin import ordered
from harness.report.labels import labels
from harness.report.merge import Arms, Sweep, published_for_arms, sweeps
from harness.report.protocol import shared_protocol
from harness.report.scores import done_only, seed_scores
from harness.report.style import Style, palette, save


@dataclass
class Context:
    """`scores` are every seed's scores, partial runs' included (the curves); `final` those of done
    runs only (the tables). `tables` collects each section's tables by name, written when all are in."""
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
    pairs: list[tuple[str, str]]
    style: Style
    per_seed: bool
    seed: int
    reps: int
    tables: dict[str, pd.DataFrame] = field(default_factory=dict)

    def figure(self, fig: Figure, name: str) -> str:
        """Save `fig` as figures/name.png and .svg; returns the PNG's path relative to report.md."""
        return save(fig, self.folder / "figures", name)


def comparisons(agents: Iterable[str], renamed: Arms) -> list[tuple[str, str]]:
    """The pairs the probability of improvement compares: `sac` against every other agent, and the
    arms an agent was split into by configuration (see `merge.arms`) against each other, each pair once."""
    names = ordered(agents)
    pairs = [("sac", other) for other in names if other != "sac"] if "sac" in names else []
    for _, members in renamed.values():
        present = [a for a in members if a in names]
        pairs += [(a, b) for i, a in enumerate(present) for b in present[i + 1:]]
    return pairs


def context(folder: Path, directories: list[Path], runs: pd.DataFrame, rows: dict[str, pd.DataFrame],
            renamed: Arms, band: str, per_seed: bool, seed: int, reps: int, ylim: str) -> Context:
    """The context of merged runs (`merge.merge`) for a report written into `folder`."""
    swept = sweeps(runs)
    scores = seed_scores(rows["evals"])
    final = done_only(scores, runs)
    return Context(folder, directories, runs, rows["evals"], rows["train"], rows["values"], renamed, swept,
                   published_for_arms(reference.load(), renamed), scores, final,
                   comparisons(final["agent"].unique(), renamed),
                   Style(palette(runs["agent"], swept), band, ylim, shared_protocol(runs), labels(runs)),
                   per_seed, seed, reps)
