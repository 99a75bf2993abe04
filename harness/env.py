"""DeepMind Control tasks as flat float32 vectors, with time limits as truncations.

The harness counts its own episode steps and gives dm_control an infinite time limit, so that
the end of an episode by time is a *truncation* (the state is not terminal; targets bootstrap
through it), while a task's own termination (discount 0) is terminal.
"""

from dataclasses import dataclass

import numpy as np
import torch

from harness import gl
from harness.errors import unknown

# Importing this module imports dm_control, setting MUJOCO_GL first unless the user set it (see
# harness.gl): the one harness module whose import changes the process's state, and so that of
# every module that imports it (loop, policy, record, suite). It stays at import because TASKS,
# which every suite and command line check reads, is dm_control's list.
suite = gl.import_suite()

TASKS = sorted(f"{d}-{t}" for d, t in suite.ALL_TASKS)


@dataclass
class Step:
    obs: np.ndarray
    reward: float
    terminal: bool
    truncated: bool

    @property
    def last(self) -> bool:
        return self.terminal or self.truncated


def split_task(task: str) -> tuple[str, str]:
    """'cartpole-swingup' -> ('cartpole', 'swingup'); domains use underscores, never hyphens."""
    if task not in TASKS:
        raise unknown("task", task, TASKS)
    domain, name = task.split("-", 1)
    return domain, name


class Env:
    """One dm_control task; actions in [-1, 1] are mapped onto the task's own bounds."""

    def __init__(self, task: str, random: int | np.random.RandomState, episode_steps: int = 1000,
                 action_repeat: int = 1) -> None:
        """`random` seeds the task's initial states: an int, or a RandomState from `harness.seeding`."""
        domain, name = split_task(task)
        self.dm = suite.load(domain, name, task_kwargs={"random": random, "time_limit": float("inf")})
        self.task = task
        self.episode_steps, self.action_repeat = episode_steps, action_repeat
        self.keys = list(self.dm.observation_spec())
        spec = self.dm.action_spec()
        self.low, self.high = spec.minimum.astype(np.float64), spec.maximum.astype(np.float64)
        self.act_dim = int(spec.shape[0])
        self.obs_dim = sum(int(np.prod(s.shape)) for s in self.dm.observation_spec().values())
        self.t = 0

    @property
    def physics(self):
        return self.dm.physics

    def _flat(self, observation: dict) -> np.ndarray:
        return np.concatenate([np.asarray(observation[k], dtype=np.float32).reshape(-1) for k in self.keys])

    def reset(self) -> np.ndarray:
        self.t = 0
        return self._flat(self.dm.reset().observation)

    def step(self, action: np.ndarray) -> Step:
        """Apply `action` for `action_repeat` control steps, summing their rewards."""
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (self.act_dim,) or not np.all(np.abs(action) <= 1.0):
            raise ValueError(f"{self.task}: action must have shape ({self.act_dim},) within [-1, 1], got {action}")
        scaled = self.low + (action + 1.0) * 0.5 * (self.high - self.low)
        reward, terminal = 0.0, False
        for _ in range(self.action_repeat):
            ts = self.dm.step(scaled)
            reward += ts.reward or 0.0
            self.t += 1
            if ts.last():
                terminal = ts.discount == 0.0
                break
        # dm_control resets after any last step; only a zero discount makes it terminal.
        truncated = not terminal and (ts.last() or self.t >= self.episode_steps)
        return Step(self._flat(ts.observation), reward, terminal, truncated)

    def idle(self) -> bool:
        """Let a step's time pass without simulating (a diverged seed keeps its place in its group's
        lockstep); returns whether the episode's time is up."""
        self.t += self.action_repeat
        return self.t >= self.episode_steps

    def rng_state(self) -> list:
        """State of the task's random generator: at an episode boundary it is all the env holds.

        Plain types and a tensor only, so checkpoints load with `torch.load(weights_only=True)`.
        """
        name, keys, pos, has_gauss, cached = self.dm.task.random.get_state()
        return [name, torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss), float(cached)]

    def set_rng_state(self, state: list) -> None:
        name, keys, pos, has_gauss, cached = state
        self.dm.task.random.set_state((name, keys.numpy().astype(np.uint32), pos, has_gauss, cached))
