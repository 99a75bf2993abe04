"""The recipes docs/results.md gives for reading results from Python run, as written, on the
committed results, and read what they say they read."""

import re

import pytest

from conftest import ROOT

SECTION = "## Reading results from Python"


def recipes() -> list[str]:
    """The python blocks of the section, in order."""
    text = (ROOT / "docs" / "results.md").read_text()
    section = text[text.index(SECTION):]
    section = section[:section.index("\n## ", len(SECTION))]
    return re.findall(r"```python\n(.*?)```", section, re.S)


@pytest.fixture
def at_root(monkeypatch):
    monkeypatch.chdir(ROOT)


def run(code: str) -> dict:
    names: dict = {}
    exec(compile(code, "docs/results.md", "exec"), names)
    return names


def test_the_section_has_its_three_recipes():
    assert len(recipes()) == 3


def test_store_load_reads_one_folder_by_kind_and_several_folders(at_root):
    names = run(recipes()[0])
    evals, train, both = names["evals"], names["train"], names["both"]
    assert len(evals.groupby(["agent", "task", "seed"])) == 100 and evals["seed"].dtype == "int64"
    assert {"alpha", "entropy", "critic_loss"} <= set(train.columns)
    assert set(both["folder"]) == {"reports/dmc5-100k", "reports/precision-100k/bf16"}


def test_pyarrow_and_pandas_read_the_committed_runs_without_the_harness(at_root):
    names = run(recipes()[1])
    table, evals = names["table"], names["evals"]
    assert table.num_rows == len(evals) == 100 * 11 * 10  # 100 runs, 11 evaluations of 10 episodes
    assert str(table.schema.field("seed").type) == "int64"
    assert set(evals["agent"]) == {"sac", "sac-fixed", "td3", "ddpg"}


def test_a_recording_is_read_as_arrow_tables_of_its_series(at_root):
    names = run(recipes()[2])
    q = names["q"]
    assert {"/sac/q", "/sac/reward", "/sac/action", "/sac/log_prob"} <= set(names["entities"])
    assert len(q) == 1000 and list(q["step"]) == list(range(1000)) and q["q"].notna().all()
