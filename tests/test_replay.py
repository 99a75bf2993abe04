"""The replay ring buffer against a plain reference ring, through and after its wrap."""

import numpy as np
import torch

from harness.replay import FIELDS, Replay
from harness.seeding import generators

CAPACITY, SEEDS, OBS, ACT, EPISODE = 7, 3, 4, 2, 4


def transitions(n: int, seed: int = 0) -> list[dict[str, torch.Tensor]]:
    """Episodes as the loop makes them: each obs is the previous next_obs until the episode ends,
    by truncation every EPISODE steps or, here and there, a terminal state; values are distinct."""
    g = torch.Generator().manual_seed(seed)
    obs, t, out = torch.randn(SEEDS, OBS, generator=g), torch.zeros(SEEDS, dtype=torch.int64), []
    for _ in range(n):
        not_done = (torch.rand(SEEDS, generator=g) > 0.15).float()
        t += 1
        last = (not_done == 0) | (t >= EPISODE)
        tr = {"obs": obs, "action": torch.rand(SEEDS, ACT, generator=g), "reward": torch.randn(SEEDS, generator=g),
              "next_obs": torch.randn(SEEDS, OBS, generator=g), "not_done": not_done, "last": last}
        out.append(tr)
        obs = torch.where(last.unsqueeze(1), torch.randn(SEEDS, OBS, generator=g), tr["next_obs"])
        t[last] = 0
    return out


class ReferenceRing:
    """The textbook ring buffer: each transition whole in slot t % capacity, per seed."""

    def __init__(self) -> None:
        self.slots: list[dict | None] = [None] * CAPACITY
        self.t = 0

    def add(self, tr: dict) -> None:
        self.slots[self.t % CAPACITY] = {k: tr[k].clone() for k in FIELDS}
        self.t += 1

    def size(self) -> int:
        return min(self.t, CAPACITY)

    def expected(self, s: int, slot: int, key: str) -> torch.Tensor:
        tr = self.slots[slot]
        if key == "next_obs" and tr["not_done"][s] == 0:
            return tr["obs"][s]  # a terminal next observation is not kept: no target reads it
        return tr[key][s]


def make() -> Replay:
    return Replay(generators(range(SEEDS), "replay"), CAPACITY, OBS, ACT, torch.device("cpu"), EPISODE)


def test_contents_and_sampling_match_a_reference_ring_after_the_wrap():
    replay, ref = make(), ReferenceRing()
    sampler = generators(range(SEEDS), "replay")  # the same streams, to predict the indices
    data = transitions(6 * CAPACITY + 2)
    assert any(tr["not_done"].min() == 0 for tr in data) and any(tr["last"].any() for tr in data)
    for n, tr in enumerate(data, 1):
        replay.add(**tr)
        ref.add(tr)
        assert replay.size == ref.size() and replay.pos == n % CAPACITY
        held = replay.gather(torch.arange(ref.size()).expand(SEEDS, -1))
        for s in range(SEEDS):
            for slot in range(ref.size()):
                for key in FIELDS:
                    assert torch.equal(held[key][s, slot], ref.expected(s, slot, key)), (n, s, slot, key)
        batch = replay.sample(5)
        idx = [torch.randint(ref.size(), (5,), generator=g) for g in sampler]
        for s in range(SEEDS):
            for key in FIELDS:
                expected = torch.stack([ref.expected(s, i, key) for i in idx[s].tolist()])
                assert torch.equal(batch[key][s], expected)


def test_each_observation_is_stored_once():
    replay = make()
    obs_bytes = replay.data["frames"].nbytes
    assert replay.n_frames == CAPACITY + CAPACITY // EPISODE + 2
    assert obs_bytes < 2 * SEEDS * CAPACITY * OBS * 4  # obs and next_obs, stored apart


def test_a_wrapped_buffer_saved_and_loaded_samples_the_same(tmp_path):
    from harness import checkpoint

    a = make()
    for tr in transitions(3 * CAPACITY + 3):
        a.add(**tr)
    checkpoint.save(tmp_path / "ckpt", {"replay": a.state()}, a.arrays())
    state, arrays = checkpoint.load(tmp_path / "ckpt")
    b = make()
    b.load(state["replay"], arrays)
    for tr in transitions(9, seed=1):  # both go on adding past the restore point, overwriting old slots
        tr["obs"] = a.gather(torch.tensor([[(a.pos - 1) % CAPACITY]] * SEEDS))["next_obs"][:, 0]
        a.add(**tr)
        b.add(**tr)
        x, y = a.sample(6), b.sample(6)
        for key in FIELDS:
            assert torch.equal(x[key], y[key])
    assert a.pos == b.pos and a.size == b.size == CAPACITY
    for key in a.data:
        np.testing.assert_array_equal(a.data[key].numpy(), b.data[key].numpy())
