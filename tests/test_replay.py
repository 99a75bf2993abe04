"""The replay ring buffer against a plain reference ring, through and after its wrap."""

import numpy as np
import pytest
import torch

from harness.replay import FIELDS, Replay
from harness.seeding import generators

CAPACITY, SEEDS, OBS, ACT, EPISODE = 7, 3, 4, 2, 4


def transitions(n: int, seed: int = 0, terminal_rate: float = 0.15) -> list[dict[str, torch.Tensor]]:
    """Episodes as the loop makes them: each obs is the previous next_obs until the episode ends,
    by truncation every EPISODE steps or, here and there, a terminal state; values are distinct."""
    g = torch.Generator().manual_seed(seed)
    obs, t, out = torch.randn(SEEDS, OBS, generator=g), torch.zeros(SEEDS, dtype=torch.int64), []
    for _ in range(n):
        not_done = (torch.rand(SEEDS, generator=g) >= terminal_rate).float()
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
    return Replay(generators(range(SEEDS), "replay"), CAPACITY, OBS, ACT, torch.device("cpu"), EPISODE, None)


# Without terminal states every episode keeps one frame more than its transitions, and some
# window of CAPACITY transitions touches CAPACITY // EPISODE + 2 episodes: every frame is in use,
# so a ring one frame shorter would lose an observation still needed (random terminals, which
# free frames, may never reach that case).
@pytest.mark.parametrize("terminal_rate", [0.15, 0.0])
def test_contents_and_sampling_match_a_reference_ring_after_the_wrap(terminal_rate):
    replay, ref = make(), ReferenceRing()
    sampler = generators(range(SEEDS), "replay")  # the same streams, to predict the indices
    data = transitions(6 * CAPACITY + 2, terminal_rate=terminal_rate)
    assert any(tr["not_done"].min() == 0 for tr in data) == (terminal_rate > 0)
    assert any(tr["last"].any() for tr in data)
    most_frames = 0
    for n, tr in enumerate(data, 1):
        replay.add(**tr)
        ref.add(tr)
        assert replay.size == ref.size() and replay.pos == n % CAPACITY
        frame, not_done = replay.data["frame"][:, :replay.size], replay.data["not_done"][:, :replay.size]
        for s in range(SEEDS):  # the frames the held transitions read: their own and their next
            used = set(frame[s].tolist()) | set(((frame[s] + 1) % replay.n_frames)[not_done[s].bool()].tolist())
            most_frames = max(most_frames, len(used))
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
    if terminal_rate == 0:
        assert most_frames == replay.n_frames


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


def test_the_loop_stores_time_limits_as_bootstrapped_and_terminal_states_as_ends(tmp_path):
    # End to end through RunGroup.collect: a time limit keeps not_done = 1 (the episode was cut,
    # the state did not end) and a terminal state stores 0. Seed 1 is made to end its episodes in a
    # terminal state every third step, so it starts episodes out of phase with seed 0, which only
    # ever hits the time limit: each seed's observations must still come back as its env gave them.
    from harness import suite
    from harness.env import Step
    from harness.loop import GroupSpec, RunGroup

    cfg = suite.load("smoke").config("sac", "cartpole-swingup", {"steps": 400, "episode_steps": 5, "hidden": 16,
                                                                  "precision": "fp32"})
    group = RunGroup(GroupSpec("smoke", "sac", "cartpole-swingup", [0, 1], cfg, tmp_path), lambda p: None)
    seen: list[list[np.ndarray]] = [[], []]  # each seed's observations, as its env returned them
    for k, env in enumerate(group.envs):
        reset, step = env.reset, env.step

        def reset_and_keep(k=k, reset=reset):
            obs = reset()
            seen[k].append(obs.copy())
            return obs

        def step_and_keep(action, k=k, env=env, step=step):
            st = step(action)
            if k == 1 and env.t % 3 == 0:
                st = Step(st.obs, st.reward, terminal=True, truncated=False)
            seen[k].append(st.obs.copy())
            return st

        env.reset, env.step = reset_and_keep, step_and_keep
    n = 14
    for _ in range(n):
        group.collect()
    held = group.replay.gather(torch.arange(n).expand(2, -1))
    # seed 0: episodes of 5 steps, all cut by the time limit; seed 1: of 3, all terminal
    assert held["not_done"][0].tolist() == [1.0] * n
    assert held["not_done"][1].tolist() == [0.0 if i % 3 == 2 else 1.0 for i in range(n)]
    for k, length in ((0, 5), (1, 3)):
        # per episode: its first observation, then one per step
        episodes = [seen[k][j:j + length + 1] for j in range(0, len(seen[k]), length + 1)]
        for i in range(n):
            e, t = divmod(i, length)
            assert np.array_equal(held["obs"][k, i].numpy(), episodes[e][t]), (k, i)
            if held["not_done"][k, i]:
                assert np.array_equal(held["next_obs"][k, i].numpy(), episodes[e][t + 1]), (k, i)
