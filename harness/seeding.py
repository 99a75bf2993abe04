"""Every random stream of a run, derived from the pair (seed, purpose) in this one place.

Seeding a run's streams with seed, seed + 1, seed + 2, ... makes seed 0's second stream seed 1's
first, so the seeds of a cell would share random numbers. A `numpy.random.SeedSequence` with
the seed as entropy and the purpose as its spawn key gives streams that numpy's design keeps
independent for every distinct (seed, purpose) pair.
"""

import numpy as np
import torch

# Recorded in every run's configuration: results made under another scheme are other experiments.
# seedsequence-2 added value_noise: under -1 the soft-value episodes drew their policy noise from
# the training stream, so measuring a critic changed what trained after it.
SCHEME = "seedsequence-2"
PURPOSES = ("init", "noise", "replay", "explore", "train_env", "eval_env", "record_env", "value_env", "value_noise")
MAX_SEED = 2**32 - 1


def sequence(seed: int, purpose: str) -> np.random.SeedSequence:
    if purpose not in PURPOSES:
        raise ValueError(f"unknown random stream {purpose!r}; streams: {', '.join(PURPOSES)}")
    if not 0 <= seed <= MAX_SEED:
        raise ValueError(f"seed must be in 0..{MAX_SEED}, got {seed}")
    return np.random.SeedSequence(seed, spawn_key=(PURPOSES.index(purpose),))


def torch_seed(seed: int, purpose: str) -> int:
    """A 64-bit seed for a torch generator."""
    return int(sequence(seed, purpose).generate_state(1, np.uint64)[0])


def generators(seeds: list[int], purpose: str, device: torch.device | str = "cpu") -> list[torch.Generator]:
    """One torch generator per seed for `purpose`."""
    return [torch.Generator(device=device).manual_seed(torch_seed(s, purpose)) for s in seeds]


def env_random(seed: int, purpose: str) -> np.random.RandomState:
    """The random state a dm_control task draws its initial states from (a legacy RandomState,
    as dm_control expects, over an MT19937 seeded from the whole SeedSequence)."""
    return np.random.RandomState(np.random.MT19937(sequence(seed, purpose)))


def env_generator(seed: int, purpose: str) -> np.random.Generator:
    """The generator a Gymnasium environment draws its initial states from (its `np_random`)."""
    return np.random.Generator(np.random.PCG64(sequence(seed, purpose)))


def agent_streams(seeds: list[int], device: torch.device | str = "cpu") -> tuple[list[torch.Generator], ...]:
    """An agent's two streams, (init, noise): its constructor's first two arguments."""
    return generators(seeds, "init"), generators(seeds, "noise", device)
