"""Per-seed replay buffers stored as one tensor per field with a leading seed dimension."""

import numpy as np
import torch

FIELDS = ("obs", "action", "reward", "next_obs", "not_done")


class Replay:
    """A ring buffer of `capacity` transitions for each of S seeds.

    All seeds add one transition per step (they step in lockstep), so they share the write
    position; each seed samples its minibatch indices from its own generator, so a seed's
    minibatches do not depend on the other seeds of the group.
    """

    def __init__(self, generators: list[torch.Generator], capacity: int, obs_dim: int, act_dim: int,
                 device: torch.device) -> None:
        s = len(generators)
        self.capacity, self.device = capacity, device
        self.data = {
            "obs": torch.zeros(s, capacity, obs_dim, device=device),
            "action": torch.zeros(s, capacity, act_dim, device=device),
            "reward": torch.zeros(s, capacity, device=device),
            "next_obs": torch.zeros(s, capacity, obs_dim, device=device),
            # 0 only for a terminal state; a time-limit truncation keeps 1 and is bootstrapped.
            "not_done": torch.zeros(s, capacity, device=device),
        }
        self.generators = generators
        self.lanes = torch.arange(s, device=device).unsqueeze(1)
        self.pos = 0
        self.size = 0

    def add(self, **transition: torch.Tensor) -> None:
        """Add one transition per seed: each field `[S, ...]`."""
        for key in FIELDS:
            self.data[key][:, self.pos] = transition[key]
        self.pos = (self.pos + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch: int) -> dict[str, torch.Tensor]:
        """A uniform minibatch per seed: each field `[S, batch, ...]`."""
        idx = torch.stack([
            torch.randint(self.size, (batch,), generator=g, device=self.device) for g in self.generators
        ])
        return {key: value[self.lanes, idx] for key, value in self.data.items()}

    def state(self) -> dict:
        """Counters and generators, for a checkpoint (the data goes through `arrays`)."""
        return {"pos": self.pos, "size": self.size, "generators": [g.get_state() for g in self.generators]}

    def arrays(self) -> dict[str, torch.Tensor]:
        """The filled part of every field, as views (no copy)."""
        return {f"replay_{k}": v[:, : self.size] for k, v in self.data.items()}

    def load(self, state: dict, arrays: dict) -> None:
        self.pos, self.size = state["pos"], state["size"]
        for k, v in self.data.items():
            for lane, saved in enumerate(arrays[f"replay_{k}"]):  # one seed at a time: bounded extra memory
                v[lane, : self.size] = torch.from_numpy(np.array(saved)).to(self.device)
        for g, s in zip(self.generators, state["generators"]):
            g.set_state(s)
