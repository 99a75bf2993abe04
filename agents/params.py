"""Hyperparameters with the values they may take, so that each key's bounds, meaning and source
sit with its default.

A value outside its bounds (gamma = 2, a NaN learning rate) would train, and train into
nonsense; the harness checks every configured value against these before anything runs. The
defaults table of docs/protocol.md, `harness list --params` and `--set`'s errors read the
meaning and source from here; neither is part of the configuration hash, which sees values only.
"""

import math
from dataclasses import dataclass, replace


@dataclass(frozen=True)
class Param:
    """A default and its valid range: numbers in [low, high] (an open end where `*_open`), or one
    of `choices`. Booleans and strings without choices take any value of their type. `doc` says
    in one line what the key does, `source` where its default comes from (a paper, a library,
    or "harness choice")."""

    default: object
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple = ()
    doc: str = ""
    source: str = ""

    def bounds(self) -> str:
        """The valid values as a table shows them: an interval, the choices, or any of a type."""
        if self.choices:
            return "one of " + ", ".join(map(str, self.choices))
        if isinstance(self.default, bool):
            return "true or false"
        if self.low is None:
            return f"any {type(self.default).__name__}"
        left = "(" if self.low_open else "["
        right = ")" if self.high_open else "]"
        show = (lambda x: f"{int(x):,}") if isinstance(self.default, int) else (lambda x: f"{x:g}")
        return f"{left}{show(self.low)}, {show(self.high)}{right}"

    def valid(self) -> str:
        """The valid values, as an error message names them."""
        return self.bounds() if self.choices or self.low is None else "in " + self.bounds()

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


def with_defaults(params: dict[str, Param], source: str, **values: object) -> dict[str, Param]:
    """The same keys, bounds and meanings, other defaults (a variant of an agent), which come from `source`."""
    return {key: replace(p, default=values[key], source=source) if key in values else p for key, p in params.items()}


# The networks, optimiser and target settings every agent shares, for a like-for-like comparison.
SAC_TABLE_1 = "Haarnoja et al. 2018a, Table 1"
SHARED = {
    "hidden": Param(256, 1, 8192, doc="units in each hidden layer of every network",
                    source=f"{SAC_TABLE_1}; TD3 repo"),
    "depth": Param(2, 1, 32, doc="hidden layers of every network", source=f"{SAC_TABLE_1}; TD3 repo"),
    "lr": Param(3e-4, 0, 1, low_open=True, doc="learning rate of every Adam optimizer: networks and temperature",
                source=f"{SAC_TABLE_1}; TD3 repo"),
    "gamma": Param(0.99, 0, 1, high_open=True,
                   doc="discount factor per chosen action (so a horizon in environment steps grows with action_repeat)",
                   source=SAC_TABLE_1),
    "tau": Param(0.005, 0, 1, low_open=True, doc="polyak step of the target networks per update",
                 source=f"{SAC_TABLE_1}; Fujimoto et al. 2018"),
}
