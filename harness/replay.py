"""Per-seed replay buffers with a leading seed dimension, each observation stored once.

A transition's next observation is the following transition's observation, so storing both
would keep every observation twice (2 of the 3 GB of a 5-seed humanoid replay). Observations
live instead in a per-seed ring of *frames*, written in order: an episode's first observation,
then each step's next observation. A transition keeps the index of its observation's frame,
and its next observation is the frame after it.

A terminal transition's next observation is not kept: every target multiplies it by
not_done = 0, so `sample` returns the transition's own observation in its place. Frames are
then at most one more per episode than transitions, and an episode that is not cut short by a
terminal state lasts `episode_len` transitions, so `capacity + capacity // episode_len + 2`
frames always hold every frame the `capacity` stored transitions use. Where the loop truncates
episodes at checkpoints (`RunGroup.collect`), at most one every `cut_every` transitions, each of
those may add a frame: `capacity // cut_every + 1` frames more.
"""

import numpy as np
import torch

FIELDS = ("obs", "action", "reward", "next_obs", "not_done")


class Replay:
    """A ring buffer of `capacity` transitions for each of S seeds.

    All seeds add one transition per step (they step in lockstep), so they share the write
    position of transitions; frames have a position per seed, since seeds start episodes at
    different steps once one terminates. Each seed samples its minibatch indices from its own
    generator, so a seed's minibatches do not depend on the other seeds of the group.
    """

    def __init__(self, generators: list[torch.Generator], capacity: int, obs_dim: int, act_dim: int,
                 device: torch.device, episode_len: int, cut_every: int | None) -> None:
        s = len(generators)
        self.capacity, self.device = capacity, device
        self.n_frames = capacity + capacity // episode_len + 2 + (capacity // cut_every + 1 if cut_every else 0)
        self.data = {
            "frames": torch.zeros(s, self.n_frames, obs_dim, device=device),
            "frame": torch.zeros(s, capacity, dtype=torch.int64, device=device),  # index of the obs's frame
            "action": torch.zeros(s, capacity, act_dim, device=device),
            "reward": torch.zeros(s, capacity, device=device),
            # 0 only for a terminal state; a time-limit truncation keeps 1 and is bootstrapped.
            "not_done": torch.zeros(s, capacity, device=device),
        }
        self.generators = generators
        self.lanes = torch.arange(s, device=device).unsqueeze(1)
        self.pos = 0
        self.size = 0
        self.frame_count = torch.zeros(s, dtype=torch.int64, device=device)  # frames each seed has written
        self.in_episode = torch.zeros(s, dtype=torch.bool, device=device)  # its next obs is its last frame

    def add(self, obs: torch.Tensor, action: torch.Tensor, reward: torch.Tensor, next_obs: torch.Tensor,
            not_done: torch.Tensor, last: torch.Tensor) -> None:
        """Add one transition per seed: each field `[S, ...]`; `last` marks the end of an episode
        (terminal or truncated), after which the seed's next `obs` is a new episode's first."""
        lanes, frames = self.lanes[:, 0], self.data["frames"]
        start = ~self.in_episode
        frames[lanes[start], self.frame_count[start] % self.n_frames] = obs[start]
        self.frame_count += start
        self.data["frame"][:, self.pos] = (self.frame_count - 1) % self.n_frames
        going_on = not_done.bool()
        frames[lanes[going_on], self.frame_count[going_on] % self.n_frames] = next_obs[going_on]
        self.frame_count += going_on
        self.in_episode = ~last.bool()
        self.data["action"][:, self.pos] = action
        self.data["reward"][:, self.pos] = reward
        self.data["not_done"][:, self.pos] = not_done
        self.pos = (self.pos + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    @property
    def frames_written(self) -> int:
        """Frames in use by the seed that has written most (all of them, once it has wrapped)."""
        return min(int(self.frame_count.max()), self.n_frames)

    def gather(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        """Transitions `idx` (`[S, B]`, slots of each seed's ring): each field `[S, B, ...]`."""
        frame, not_done = self.data["frame"][self.lanes, idx], self.data["not_done"][self.lanes, idx]
        next_frame = torch.where(not_done.bool(), (frame + 1) % self.n_frames, frame)
        return {
            "obs": self.data["frames"][self.lanes, frame],
            "action": self.data["action"][self.lanes, idx],
            "reward": self.data["reward"][self.lanes, idx],
            "next_obs": self.data["frames"][self.lanes, next_frame],
            "not_done": not_done,
        }

    def sample(self, batch: int) -> dict[str, torch.Tensor]:
        """A uniform minibatch per seed: each field `[S, batch, ...]`."""
        return self.gather(torch.stack([
            torch.randint(self.size, (batch,), generator=g, device=self.device) for g in self.generators
        ]))

    def state(self) -> dict:
        """Counters and generators, for a checkpoint (the data goes through `arrays`)."""
        return {"pos": self.pos, "size": self.size, "frame_count": self.frame_count.cpu().clone(),
                "in_episode": self.in_episode.cpu().clone(), "generators": [g.get_state() for g in self.generators]}

    def arrays(self) -> dict[str, torch.Tensor]:
        """The filled part of every stored field, as views (no copy)."""
        return {f"replay_{k}": v[:, : self.frames_written if k == "frames" else self.size] for k, v in self.data.items()}

    def load(self, state: dict, arrays: dict) -> None:
        """Restore from a checkpoint; `arrays` maps names to `checkpoint.NpyFile`s, read straight into
        the buffer one seed at a time, so a resume needs no second copy of the replay. A ValueError
        where the checkpoint's counters or arrays do not fit this buffer, which training would
        otherwise index out of its bounds."""
        pos, size, cap = state["pos"], state["size"], self.capacity
        if not (type(pos) is int and type(size) is int and 0 <= size <= cap and 0 <= pos < cap
                and (size == cap or pos == size)):
            raise ValueError(f"replay: position {pos!r} and size {size!r} do not fit its capacity {cap}")
        for key in ("frame_count", "in_episode"):
            mine, saved = getattr(self, key), state[key]
            if not isinstance(saved, torch.Tensor) or saved.shape != mine.shape or saved.dtype != mine.dtype:
                raise ValueError(f"replay: {key} is not {mine.dtype} of shape {tuple(mine.shape)}")
        if (state["frame_count"] < 0).any():
            raise ValueError("replay: frame_count below 0")
        self.pos, self.size = pos, size
        self.frame_count.copy_(state["frame_count"])
        self.in_episode.copy_(state["in_episode"])
        for k, v in self.data.items():
            n = self.frames_written if k == "frames" else self.size
            shape = (v.shape[0], n, *v.shape[2:])
            if arrays[f"replay_{k}"].shape != shape:
                raise ValueError(f"replay: replay_{k} has shape {arrays[f'replay_{k}'].shape}, not {shape}")
            for lane in range(v.shape[0]):
                dest = v[lane, :n]
                if dest.device.type == "cpu":
                    arrays[f"replay_{k}"].read_lane(lane, dest.numpy())
                else:  # through one seed's worth of host memory
                    host = np.empty(tuple(dest.shape), dtype=str(dest.dtype).removeprefix("torch."))
                    arrays[f"replay_{k}"].read_lane(lane, host)
                    dest.copy_(torch.from_numpy(host))
        if not ((self.data["frame"] >= 0) & (self.data["frame"] < self.n_frames)).all():
            raise ValueError(f"replay: frame indices outside its {self.n_frames} frames")
        if len(state["generators"]) != len(self.generators):
            raise ValueError("replay: generators must be one per seed")
        for g, s in zip(self.generators, state["generators"]):
            g.set_state(s)
