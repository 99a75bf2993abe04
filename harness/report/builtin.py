"""The agents as a report knows them: ours first, in a fixed order, each in a colour of its own.

Only the built-in agents are known this way; a results folder cannot choose code to import
(docs/results.md), so any other agent is ordered by name and takes a spare colour (`style`).
"""

import re
from collections.abc import Iterable

AGENT_ORDER = ("sac", "sac-fixed", "td3", "ddpg")
COLORS = {"sac": "tab:blue", "sac-fixed": "tab:purple", "td3": "tab:orange", "ddpg": "tab:green"}


def ordered(agents: Iterable[str]) -> list[str]:
    """Ours first, in a fixed order; then the rest with the numbers in their names compared as
    numbers, so a sweep's members come in the order of their values (alpha-3e-05, alpha-3, alpha-10)."""
    names = set(agents)
    return [a for a in AGENT_ORDER if a in names] + sorted(names - set(AGENT_ORDER), key=natural)


def natural(name: str) -> list:
    """`name` split into text and numbers (text at even places, numbers at odd), for sorting."""
    parts = re.split(r"(\d+(?:\.\d+)?(?:e[-+]?\d+)?)", name)
    return [float(p) if i % 2 else p for i, p in enumerate(parts)]


def soft_value(base: str) -> bool | None:
    """Whether a built-in agent's critic learns a soft value; None for any other agent, whose code
    the report does not import."""
    from agents import AGENTS  # brings torch: here, not for every import of the report

    return AGENTS[base].cls.soft_value if base in AGENTS else None
