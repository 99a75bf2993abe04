"""Which tasks an aggregate across tasks pools: those that every agent it compares has, so that no
agent's number averages over a task another's leaves out. Where the agents share no task at all,
each pools its own, and the table or figure says so."""

import textwrap
from dataclasses import dataclass

import pandas as pd
from matplotlib.figure import Figure

from harness.report.builtin import ordered
from harness.report.style import figure_text


@dataclass(frozen=True)
class Pooled:
    """The scores an aggregate reads, and what it pooled in words ("" where it is every task of every agent)."""
    scores: pd.DataFrame
    note: str


def shared_tasks(scores: pd.DataFrame) -> Pooled:
    """`scores` of the tasks every agent in them has; all of them, with a note, where they share none."""
    tasks = {agent: set(g["task"]) for agent, g in scores.groupby("agent")}
    if not tasks:
        return Pooled(scores, "")
    common, every = set.intersection(*tasks.values()), set.union(*tasks.values())
    if common == every:
        return Pooled(scores, "")
    if common:
        n = len(common)
        return Pooled(scores[scores["task"].isin(common)].reset_index(drop=True),
                      f"Pooled over the {n} task{'s' if n != 1 else ''} every agent has ({', '.join(sorted(common))}); "
                      f"left out: {', '.join(sorted(every - common))}.")
    own = "; ".join(f"{agent}: {', '.join(sorted(tasks[agent]))}" for agent in ordered(tasks))
    return Pooled(scores, f"The agents share no task, so each pools its own tasks ({own}).")


def mark(fig: Figure, note: str) -> None:
    """Say above a figure what it pooled, where that is not every task of every agent."""
    if note:
        fig.suptitle("\n".join(textwrap.wrap(figure_text(note), 100)), fontsize="small")
