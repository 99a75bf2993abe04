"""A seed's numbers do not depend on which other seeds share its run group."""

import pandas as pd
import pytest

from harness import suite
from harness.loop import GroupSpec, train_group

pytestmark = pytest.mark.slow  # three agents, each trained alone and in a group

# Six action dimensions: a lane's share of the actor's output layer (12 values) is not a multiple
# of the vector width, where an offset-dependent rounding would show (`agents.nets.adam`).
TASK = "cheetah-run"
SETTINGS = {"steps": 600, "eval_every": 300, "eval_episodes": 1, "episode_steps": 100,
            "init_steps": 200, "batch_size": 32, "hidden": 32, "precision": "fp32"}


@pytest.mark.parametrize("agent", ["sac", "td3", "ddpg"])
def test_seed_results_are_the_same_alone_and_in_a_group(tmp_path, agent):
    cfg = suite.load("smoke").config(agent, TASK, SETTINGS)
    for name, seeds in (("alone", [1]), ("group", [0, 1, 2])):
        train_group(GroupSpec("smoke", agent, TASK, seeds, cfg, tmp_path / name), lambda p: None)

    def read(name: str, kind: str) -> pd.DataFrame:
        path = tmp_path / name / "smoke" / "runs" / f"agent={agent}" / f"task={TASK}" / "seed=1"
        return pd.read_parquet(path / f"{kind}.parquet").drop(columns=["wall_time_s", "steps_per_s"], errors="ignore")

    for kind in ("evals", "train"):
        alone, group = read("alone", kind), read("group", kind)
        assert len(alone) > 0
        pd.testing.assert_frame_equal(alone, group, check_exact=True)
    # and the other seeds of the group really are different runs
    other = pd.read_parquet(tmp_path / "group" / "smoke" / "runs" / f"agent={agent}" / f"task={TASK}" / "seed=0" / "train.parquet")
    assert not other["return"].equals(read("group", "train")["return"])
