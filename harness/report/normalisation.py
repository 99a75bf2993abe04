"""Each task's score for the aggregates across tasks, as rliable states it: score = (return − low) /
(high − low), with the task's two anchors and where they came from.

- A DeepMind Control task: low 0, high its episode length in control steps (`episode_steps` of the
  runs' config.json), since its rewards lie in [0, 1] per step: return / 1000 at the default length.
- A Gymnasium task: the anchors shipped in `harness/data/score_anchors.csv` for its environment at
  any version (a random policy's score and a published final score, each with its source and the
  version it was measured on); else the `return_scale` its runs' config.json declares, shown as
  declared by the run, since a folder's own files can say anything.
- Any other task has no anchors and is left out of every aggregate, and the report says so.

The report reads folders and shipped data only, never an environment's code.
"""

import json
from dataclasses import dataclass
from importlib import resources

import numpy as np
import pandas as pd

from harness.env import GYM_PREFIX
from harness.reference import family


@dataclass(frozen=True)
class Anchor:
    """A task's anchors: `kind` names them in words, the same for every task normalised alike (an
    axis label); `bounded` where they are the lowest and highest return an episode can have, so
    that every score lies in [0, 1]."""
    low: float
    high: float
    kind: str
    bounded: bool


@dataclass(frozen=True)
class Normalisation:
    """Every task's anchors, and the tasks left out of the aggregates with the reason why."""
    anchors: dict[str, Anchor]
    left_out: dict[str, str]

    def scores(self, task: str, returns: np.ndarray) -> np.ndarray:
        a = self.anchors[task]
        return (returns - a.low) / (a.high - a.low)

    def label(self, tasks: set[str] | None = None) -> str:
        """Which score the tasks (all with anchors where None) take, in words short enough for an axis."""
        kinds = sorted({a.kind for t, a in self.anchors.items() if tasks is None or t in tasks})
        return "; ".join(kinds) or "no task has anchors"

    def bounded(self, tasks: set[str]) -> bool:
        return all(self.anchors[t].bounded for t in tasks if t in self.anchors)

    def text(self) -> str:
        """The report's paragraph: each task's anchors, and each task left out and why."""
        by_kind: dict[str, list[str]] = {}
        for task, a in sorted(self.anchors.items()):
            by_kind.setdefault(a.kind, []).append(f"{task} ({a.low:g} to {a.high:g})")
        parts = [f"{kind}: {', '.join(tasks)}" for kind, tasks in by_kind.items()]
        return ("Scores across tasks are (return − low) / (high − low) per task, as rliable defines them. "
                + ("; ".join(parts) + "." if parts else "No task has anchors.") + self.omitted())

    def omitted(self) -> str:
        """' Left out of every aggregate: task (why); ...', or '' where no task is."""
        if not self.left_out:
            return ""
        return " Left out of every aggregate: " + "; ".join(f"{t} ({why})" for t, why in sorted(self.left_out.items())) + "."


def shipped() -> pd.DataFrame:
    """The published anchors for Gymnasium tasks, one row per environment (any version)."""
    with resources.files("harness").joinpath("data/score_anchors.csv").open() as f:
        return pd.read_csv(f, keep_default_na=False).set_index("task")


def dmc(steps: int) -> Anchor:
    return Anchor(0.0, float(steps), f"return / {steps} (DMC: rewards in [0, 1] per step)", True)


def normalisation(runs: pd.DataFrame) -> Normalisation:
    """The anchors of every task in `runs` (`merge.read_runs`), each from what all its runs agree on."""
    table = shipped()
    anchors, left_out = {}, {}
    for task, g in runs.groupby("task"):
        if not task.startswith(GYM_PREFIX):
            steps = set(g["episode_steps"].dropna().astype(int)) or {1000}
            if len(steps) == 1:
                anchors[task] = dmc(steps.pop())
            else:
                left_out[task] = f"its runs differ in episode length: {', '.join(map(str, sorted(steps)))}"
        elif family(task) in table.index:
            r = table.loc[family(task)]
            anchors[task] = Anchor(float(r["low"]), float(r["high"]),
                                   f"(return − {r['low_source']}) / ({r['high_source']} − {r['low_source']})", False)
        else:
            declared = set(g["return_scale"].dropna())
            if len(declared) == 1 and (scale := valid(declared.pop())):
                anchors[task] = Anchor(*scale, "(return − low) / (high − low) declared by the run", False)
            elif declared:
                left_out[task] = "its runs declare different or malformed return scales"
            else:
                left_out[task] = "no published anchors, and its runs declare no return scale"
    return Normalisation(anchors, left_out)


def valid(text: str) -> tuple[float, float] | None:
    """A declared return scale as (low, high), where it is two finite numbers with low < high."""
    try:
        low, high = (float(x) for x in json.loads(text))
    except (TypeError, ValueError):
        return None
    return (low, high) if np.isfinite(low) and np.isfinite(high) and low < high else None
