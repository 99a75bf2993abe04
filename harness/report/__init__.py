"""`harness report`: tables, figures and a report.md for one or more suites' results, finished or not.

A seed's score at a step is the mean of its evaluation episodes there (`scores`); every statistic
is then across seeds (and, for aggregates, across tasks on each task's normalised score,
`normalisation`). The report is its sections in order (`SECTIONS`), one module each, every one reading
what it needs from one `context.Context`.

    <out>/report.md  <out>/figures/*.png|svg  <out>/tables/*.csv
"""

from pathlib import Path

import pandas as pd

from harness import store
from harness.errors import UserError
from harness.report import (aggregates, compute, credits, curves, efficiency, header, overestimation, pairs,
                            performance, profile, runs, seeds, sensitivity, temperature, train_columns)
from harness.report.bands import BANDS
from harness.report.context import check_comparisons, context
from harness.report.merge import Arms, merge
from harness.report.style import YLIMS

SECTIONS = (header, runs, curves, performance, aggregates, pairs, seeds, efficiency, profile, temperature,
            train_columns, sensitivity, overestimation, compute, credits)


def write_report(directories: Path | list[Path], out: Path, band: str = "ci", per_seed: bool = False, seed: int = 0,
                 reps: int = 2000, ylim: str = "task", agents: list[str] | None = None, baseline: str | None = None,
                 pairs: list[tuple[str, str]] | None = None, plot_train: list[str] | None = None) -> Path:
    """Read one or more results folders and write report.md, figures/ and tables/ under `out`
    (only `agents`' runs, where given). The probability of improvement compares `baseline` with every
    other agent, or exactly the `pairs` given (`context.comparisons`); `plot_train` names
    train.parquet columns to draw over steps (`train_columns`). The whole report is written before any of it reaches
    `out` (`store.staged`): a full disk leaves the previous report there whole."""
    if band not in BANDS:
        raise UserError(f"--band must be one of {', '.join(BANDS)}, got {band!r}")
    if ylim not in YLIMS:
        raise UserError(f"--ylim must be one of {', '.join(YLIMS)}, got {ylim!r}")
    if reps <= 0:
        raise UserError(f"--reps must be positive, got {reps}")
    if seed < 0:
        raise UserError(f"--seed must not be negative (numpy seeds the bootstrap with it), got {seed}")
    directories = [Path(d) for d in (directories if isinstance(directories, list) else [directories])]
    out = Path(out)
    store.check_output(out)
    merged_runs, rows, renamed = merge(directories, agents)
    check_comparisons(merged_runs["agent"].unique(), baseline, pairs)
    train_columns.check(rows["train"], plot_train or [])
    with store.staged(out) as folder:
        compose(folder, directories, merged_runs, rows, renamed, band, per_seed, seed, reps, ylim, baseline, pairs,
                plot_train)
    return out / "report.md"


def compose(folder: Path, directories: list[Path], merged_runs: pd.DataFrame, rows: dict[str, pd.DataFrame],
            renamed: Arms, band: str, per_seed: bool, seed: int, reps: int, ylim: str, baseline: str | None = None,
            pairs: list[tuple[str, str]] | None = None, plot_train: list[str] | None = None) -> None:
    """Write report.md, figures/ and tables/ of merged runs (`merge.merge`) into `folder`: each section
    in turn, then the tables they gave."""
    ctx = context(folder, directories, merged_runs, rows, renamed, band, per_seed, seed, reps, ylim, baseline, pairs,
                  plot_train)
    md = [line for section in SECTIONS for line in section.section(ctx)]
    tables = folder / "tables"
    tables.mkdir(parents=True, exist_ok=True)
    for name, table in ctx.tables.items():
        table.to_csv(tables / f"{name}.csv", index=False)
    md += ["Tables: " + ", ".join(f"[{name}.csv](tables/{name}.csv)" for name in ctx.tables), ""]
    (folder / "report.md").write_text("\n".join(md))
