"""Hyperparameters with the values they may take, so that each key's bounds sit with its default.

A value outside its bounds (gamma = 2, a NaN learning rate) would train, and train into
nonsense; the harness checks every configured value against these before anything runs.
"""

import math
from dataclasses import dataclass, replace


@dataclass(frozen=True)
class Param:
    """A default and its valid range: numbers in [low, high] (an open end where `*_open`), or one
    of `choices`. Booleans and strings without choices take any value of their type."""

    default: object
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple = ()

    def valid(self) -> str:
        """The valid values, as an error message names them."""
        if self.choices:
            return "one of " + ", ".join(map(str, self.choices))
        left = "(" if self.low_open else "["
        right = ")" if self.high_open else "]"
        show = (lambda x: f"{int(x):,}") if isinstance(self.default, int) else (lambda x: f"{x:g}")
        return f"in {left}{show(self.low)}, {show(self.high)}{right}"

    def accepts(self, value: object) -> bool:
        if self.choices:
            return value in self.choices
        if self.low is None:
            return True
        if not math.isfinite(value):
            return False
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below


def defaults(params: dict[str, Param]) -> dict:
    return {key: p.default for key, p in params.items()}


def with_defaults(params: dict[str, Param], **values: object) -> dict[str, Param]:
    """The same keys and bounds, other defaults (a variant of an agent)."""
    return {key: replace(p, default=values.pop(key)) if key in values else p for key, p in params.items()}


# The networks, optimiser and target settings every agent shares, for a like-for-like comparison.
SHARED = {
    "hidden": Param(256, 1, 8192),
    "depth": Param(2, 1, 32),
    "lr": Param(3e-4, 0, 1, low_open=True),
    "gamma": Param(0.99, 0, 1, high_open=True),
    "tau": Param(0.005, 0, 1, low_open=True),
}
