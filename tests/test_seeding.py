"""Every random stream of a run comes from (seed, purpose), and no two of them share numbers."""

import itertools
import json

import numpy as np
import pytest
import torch

from harness import config, runstate, seeding, store, suite
from harness.errors import UserError
from harness.planning import plan

SEEDS = range(10)


def first_draws(seed: int, purpose: str) -> tuple:
    """The first numbers each kind of generator of this stream gives: torch's and the env's."""
    (g,) = seeding.generators([seed], purpose)
    return tuple(torch.rand(4, generator=g).tolist()) + tuple(seeding.env_random(seed, purpose).random_sample(4))


def test_first_draws_differ_for_every_pair_of_seed_and_purpose():
    draws = {(s, p): first_draws(s, p) for s in SEEDS for p in seeding.PURPOSES}
    for (a, da), (b, db) in itertools.combinations(draws.items(), 2):
        assert not set(da[:4]) & set(db[:4]), (a, b)  # torch streams
        assert not set(da[4:]) & set(db[4:]), (a, b)  # environment streams


def test_the_old_offsets_overlapped_and_the_new_streams_do_not():
    """Seed 0's noise stream was seed 1's init stream (seeds s and s + 1); now they differ."""
    old_noise_0, old_init_1 = torch.Generator().manual_seed(0 + 1), torch.Generator().manual_seed(1)
    assert torch.equal(torch.rand(4, generator=old_noise_0), torch.rand(4, generator=old_init_1))
    assert first_draws(0, "noise") != first_draws(1, "init")


def test_streams_are_reproducible_and_checked():
    assert first_draws(3, "replay") == first_draws(3, "replay")
    assert first_draws(seeding.MAX_SEED, "eval_env") == first_draws(seeding.MAX_SEED, "eval_env")
    with pytest.raises(ValueError, match="unknown random stream"):
        seeding.sequence(0, "nope")
    with pytest.raises(ValueError, match="seed must be in"):
        seeding.sequence(seeding.MAX_SEED + 1, "init")


def test_the_scheme_is_part_of_the_configuration():
    cfg = config.defaults("sac")
    assert cfg["seeding"] == seeding.SCHEME
    with pytest.raises(UserError, match="seeding must be one of"):
        config.resolve("sac", [("--set", {"seeding": "offsets"})])


def test_a_run_made_with_the_old_streams_is_not_mixed_with_new_ones(tmp_path):
    """A results folder from before the change: its runs' configurations lack `seeding`."""
    smoke = suite.load("smoke")
    cfg = smoke.config("sac", "cartpole-swingup", {"precision": "fp32"})
    old = {k: v for k, v in cfg.items() if k != "seeding"}
    run = store.run_dir(tmp_path, "smoke", "sac", "cartpole-swingup", 0)
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"config": old, "config_hash": config.config_hash(old)}))
    runstate.finish(run, cfg["steps"], None)
    with pytest.raises(UserError, match=f"seeding: None -> '{seeding.SCHEME}'"):
        plan(smoke, [0], ["sac"], ["cartpole-swingup"], {"precision": "fp32"}, tmp_path, False, False, "cpu")


def test_an_env_stream_decides_the_initial_states():
    from harness.dmc import DmcEnv

    a, b = (DmcEnv("cartpole-swingup", seeding.env_random(4, "eval_env")) for _ in range(2))
    c = DmcEnv("cartpole-swingup", seeding.env_random(4, "train_env"))
    first = [a.reset(), b.reset(), c.reset()]
    np.testing.assert_array_equal(first[0], first[1])
    assert not np.array_equal(first[0], first[2])
