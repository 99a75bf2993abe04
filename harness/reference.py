"""Published DeepMind Control returns shipped with the harness (harness/data/published_returns.csv).

Each row is one number someone published: mean evaluation return across their seeds at some
environment step, with its source, licence and notes. `agent` maps their algorithm onto ours
(empty where no agent of ours matches, e.g. D4PG).
"""

from importlib import resources

import numpy as np
import pandas as pd


def load() -> pd.DataFrame:
    """Rows mapped onto our agents, with `std` parsed from `std_or_ci` ("std=9.5" -> 9.5, else NaN)."""
    with resources.files("harness").joinpath("data/published_returns.csv").open() as f:
        df = pd.read_csv(f, keep_default_na=False, dtype={"agent": str, "std_or_ci": str})
    df = df[df["agent"] != ""]
    # One set of runs published twice (SimbaV2's SAC baseline on humanoid-walk is SimBa's runs) is
    # one piece of evidence: keep the first source, so it is neither plotted nor counted twice.
    df = df.drop_duplicates(subset=["agent", "task", "env_steps", "mean_return", "std_or_ci", "n_seeds"]).copy()
    df["std"] = [float(s.removeprefix("std=")) if s.startswith("std=") else np.nan for s in df["std_or_ci"]]
    df["env_steps"] = df["env_steps"].astype(int)
    df["mean_return"] = df["mean_return"].astype(float)
    return df.reset_index(drop=True)


def licenses() -> pd.DataFrame:
    """One row per source: its short label, full source string and licence, for the report's credits."""
    df = load()
    return df[["label", "source", "license"]].drop_duplicates().sort_values(["label", "source"]).reset_index(drop=True)
