"""The agents as a report knows them: the built-in ones (`agents.AGENTS`) first, in the order it
lists them, each in the colour its spec names; any other agent after them.

Only the built-in agents are read: a results folder cannot choose code to import
(docs/results.md), so an agent from elsewhere is ordered by name and takes a spare colour (`style`).
"""

import re
from collections.abc import Iterable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from agents import AgentSpec


def builtin() -> dict[str, "AgentSpec"]:
    """`agents.AGENTS`, imported when first asked for: it brings torch, which importing the report
    (as `harness seeds` does) need not."""
    from agents import AGENTS

    return AGENTS


def ordered(agents: Iterable[str]) -> list[str]:
    """Ours first, in the order `agents.AGENTS` lists them; then the rest with the numbers in their names compared as
    numbers, so a sweep's members come in the order of their values (alpha-3e-05, alpha-3, alpha-10)."""
    names, ours = set(agents), list(builtin())
    return [a for a in ours if a in names] + sorted(names - set(ours), key=natural)


def natural(name: str) -> list:
    """`name` split into text and numbers (text at even places, numbers at odd), for sorting."""
    parts = re.split(r"(\d+(?:\.\d+)?(?:e[-+]?\d+)?)", name)
    return [float(p) if i % 2 else p for i, p in enumerate(parts)]


def colors() -> dict[str, str]:
    """Each built-in agent's colour, the same in every report."""
    return {name: spec.color for name, spec in builtin().items()}


def soft_value(base: str) -> bool | None:
    """Whether a built-in agent's critic learns a soft value; None for any other agent, whose code
    the report does not import."""
    specs = builtin()
    return specs[base].cls.soft_value if base in specs else None
