"""Text as report.md holds it: text from a results folder made safe, tables, numbers, file names, images."""

import re

import numpy as np

# Characters markdown or HTML reads as markup: a table's |, a tag's <, a link's [, a code span's `,
# emphasis, math, an entity, a heading. `_` is left alone: within a word (value_episodes) it is text.
MARKUP = re.compile(r"([\\`*\[\]<>|$~&#])")
# Line breaks, which would end a table row or start a heading, and other control characters.
CONTROL = re.compile(r"[\x00-\x1f\x7f\x85\u2028\u2029]")


def md_text(text: object, code: bool = False) -> str:
    """Text from a results folder (a name, a reason, a setting, a CPU) as report.md must hold it: on
    one line, and shown as it is, never read as markup; every such text goes through here. `code`
    makes it a code span, fenced by more backticks than it holds in a row (escapes do not work there)."""
    text = CONTROL.sub(" ", str(text))
    if not code:
        return MARKUP.sub(r"\\\1", text)
    fence = "`" * (1 + max(map(len, re.findall("`+", text)), default=0))
    pad = " " if text.startswith("`") or text.endswith("`") else ""
    return f"{fence}{pad}{text}{pad}{fence}"


def md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def fmt(x: float, digits: int = 1) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def file_name(text: str) -> str:
    """A setting's name from a results folder as part of a figure's or table's file name: what is not a
    letter, digit, '.', '+' or '-' becomes '_', so that it can make no path and break no line."""
    return re.sub(r"[^A-Za-z0-9.+-]+", "_", text)[:100]


def image(path: str, alt: str) -> str:
    return f"![{alt}]({path}) ([SVG]({path.removesuffix('.png')}.svg))"
