"""The replay ring buffer against a plain reference ring, through and after its wrap."""

import numpy as np
import torch

from harness.replay import FIELDS, Replay
from harness.seeding import generators

CAPACITY, SEEDS, OBS, ACT = 7, 3, 4, 2


def transitions(n: int) -> list[dict[str, torch.Tensor]]:
    """Distinct values everywhere, so a misplaced row cannot match by accident."""
    g = torch.Generator().manual_seed(0)
    return [{"obs": torch.randn(SEEDS, OBS, generator=g), "action": torch.rand(SEEDS, ACT, generator=g),
             "reward": torch.randn(SEEDS, generator=g), "next_obs": torch.randn(SEEDS, OBS, generator=g),
             "not_done": (torch.rand(SEEDS, generator=g) > 0.2).float()} for _ in range(n)]


class ReferenceRing:
    """The textbook ring buffer: a Python list per seed, slot t % capacity."""

    def __init__(self) -> None:
        self.slots: list[list[dict] | None] = [None] * CAPACITY
        self.t = 0

    def add(self, tr: dict) -> None:
        self.slots[self.t % CAPACITY] = [{k: v[s] for k, v in tr.items()} for s in range(SEEDS)]
        self.t += 1

    def size(self) -> int:
        return min(self.t, CAPACITY)


def test_contents_and_sampling_match_a_reference_ring_after_the_wrap():
    replay, ref = Replay(generators(range(SEEDS), "replay"), CAPACITY, OBS, ACT, torch.device("cpu")), ReferenceRing()
    sampler = generators(range(SEEDS), "replay")  # the same streams, to predict the indices
    for n, tr in enumerate(transitions(3 * CAPACITY + 2), 1):
        replay.add(**tr)
        ref.add(tr)
        assert replay.size == ref.size() and replay.pos == n % CAPACITY
        for slot in range(ref.size()):
            for s in range(SEEDS):
                for key in FIELDS:
                    assert torch.equal(replay.data[key][s, slot], ref.slots[slot][s][key])
        batch = replay.sample(5)
        idx = [torch.randint(ref.size(), (5,), generator=g) for g in sampler]
        for s in range(SEEDS):
            assert int(idx[s].max()) < ref.size()
            for key in FIELDS:
                expected = torch.stack([ref.slots[i][s][key] for i in idx[s].tolist()])
                assert torch.equal(batch[key][s], expected)


def test_a_wrapped_buffer_saved_and_loaded_samples_the_same():
    data = transitions(2 * CAPACITY + 3)
    a = Replay(generators(range(SEEDS), "replay"), CAPACITY, OBS, ACT, torch.device("cpu"))
    for tr in data:
        a.add(**tr)
    state, arrays = a.state(), {k: v.numpy().copy() for k, v in a.arrays().items()}
    b = Replay(generators(range(SEEDS), "replay"), CAPACITY, OBS, ACT, torch.device("cpu"))
    b.load(state, arrays)
    for tr in transitions(4):  # both go on adding past the restore point, overwriting old slots
        a.add(**tr)
        b.add(**tr)
        x, y = a.sample(6), b.sample(6)
        for key in FIELDS:
            assert torch.equal(x[key], y[key])
    assert a.pos == b.pos and a.size == b.size == CAPACITY
    np.testing.assert_array_equal(a.data["obs"].numpy(), b.data["obs"].numpy())
