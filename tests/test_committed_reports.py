"""Each committed report under reports/ is what `harness report` makes of its runs now: regenerated
by the command its README states, every table holds the numbers committed. A change to figures,
wording or layout keeps them; a change that moves a number must regenerate the report and say so.
A folder whose README plans its report for later (dmc5-500k, until its runs are done) has none
committed yet, and nothing to compare."""

import re
import shlex
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from conftest import cli_main

ROOT = Path(__file__).resolve().parents[1]
REPORTS = sorted(p.parent.name for p in (ROOT / "reports").glob("*/report.md"))


def report_command(name: str) -> list[str]:
    """The arguments of the `harness report` line in the report's README."""
    found = re.findall(r"^harness report (.+)$", (ROOT / "reports" / name / "README.md").read_text(), re.MULTILINE)
    assert len(found) == 1, f"reports/{name}/README.md should state one `harness report` command, has {found}"
    return shlex.split(found[0])


def with_out(args: list[str], out: Path) -> list[str]:
    i = args.index("--out")
    return [*args[:i + 1], str(out), *args[i + 2:]]


def assert_same_numbers(committed: pd.DataFrame, made: pd.DataFrame, where: str) -> None:
    assert list(committed.columns) == list(made.columns) and len(committed) == len(made), where
    for column in committed.columns:
        a, b = committed[column], made[column]
        if pd.api.types.is_numeric_dtype(a) and pd.api.types.is_numeric_dtype(b):
            np.testing.assert_allclose(a.to_numpy(float), b.to_numpy(float), rtol=1e-9, atol=1e-12, equal_nan=True,
                                       err_msg=f"{where}: {column}")
        else:
            assert a.fillna("").astype(str).tolist() == b.fillna("").astype(str).tolist(), f"{where}: {column}"


def test_every_committed_report_states_its_command():
    assert {"dmc5-100k", "alpha-100k", "precision-100k", "precision-30k"} <= set(REPORTS)
    for name in REPORTS:
        assert with_out(report_command(name), Path("x"))[0].startswith("reports/")


@pytest.mark.slow
@pytest.mark.parametrize("name", REPORTS)
def test_a_committed_reports_tables_are_what_its_command_makes_of_its_runs(name, tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    assert cli_main(monkeypatch, "report", *with_out(report_command(name), tmp_path / name)) == 0
    committed = sorted(p.name for p in (ROOT / "reports" / name / "tables").glob("*.csv"))
    made = sorted(p.name for p in (tmp_path / name / "tables").glob("*.csv"))
    assert committed == made
    for table in committed:
        assert_same_numbers(pd.read_csv(ROOT / "reports" / name / "tables" / table),
                            pd.read_csv(tmp_path / name / "tables" / table), f"reports/{name}/tables/{table}")
