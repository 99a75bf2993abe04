"""DeepMind Control tasks behind the environment interface (`harness.env`).

The tasks run with an infinite dm_control time limit: `Env` ends episodes by time itself, as
truncations, while a step dm_control ends with discount 0 is terminal.
"""

from functools import cache

import numpy as np
import torch

from harness import gl, seeding
from harness.env import Env
from harness.errors import unknown


@cache
def suite():
    """`dm_control.suite`, imported with MUJOCO_GL chosen first (`harness.gl`)."""
    return gl.import_suite()


@cache
def tasks() -> list[str]:
    """Every task dm_control has, as `domain-task`."""
    return sorted(f"{d}-{t}" for d, t in suite().ALL_TASKS)


def split_task(task: str) -> tuple[str, str]:
    """'cartpole-swingup' -> ('cartpole', 'swingup'); domains use underscores, never hyphens."""
    if task not in tasks():
        raise unknown("task", task, tasks())
    domain, name = task.split("-", 1)
    return domain, name


class DmcEnv(Env):
    """One dm_control task; its observation dict flattened in the task's own key order.

    The suite's tasks run to their time limit, a group's seeds in step: `ends_early` is False, and
    a task that terminates checkpoints only where its seeds happen to be between episodes together.
    """

    ends_early = False

    def __init__(self, task: str, random: int | np.random.RandomState, episode_steps: int = 1000,
                 action_repeat: int = 1) -> None:
        """`random` seeds the task's initial states: an int, or a RandomState from `harness.seeding`."""
        super().__init__(episode_steps, action_repeat)
        domain, name = split_task(task)
        self.dm = suite().load(domain, name, task_kwargs={"random": random, "time_limit": float("inf")})
        self.task = task
        self.keys = list(self.dm.observation_spec())
        spec = self.dm.action_spec()
        self.low, self.high = spec.minimum.astype(np.float64), spec.maximum.astype(np.float64)
        self.act_dim = int(spec.shape[0])
        self.obs_dim = sum(int(np.prod(s.shape)) for s in self.dm.observation_spec().values())
        self.control_timestep = float(self.dm.control_timestep())

    @classmethod
    def check(cls, task: str) -> None:
        split_task(task)

    @classmethod
    def seeded(cls, task: str, seed: int, purpose: str, episode_steps: int, action_repeat: int) -> "DmcEnv":
        return cls(task, seeding.env_random(seed, purpose), episode_steps, action_repeat)

    @property
    def physics(self):
        return self.dm.physics

    def _flat(self, observation: dict) -> np.ndarray:
        return np.concatenate([np.asarray(observation[k], dtype=np.float32).reshape(-1) for k in self.keys])

    def _reset(self) -> np.ndarray:
        return self._flat(self.dm.reset().observation)

    def _control_step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool]:
        ts = self.dm.step(action)
        # dm_control resets after any last step; only a zero discount makes it terminal.
        return self._flat(ts.observation), ts.reward or 0.0, ts.last(), ts.last() and ts.discount == 0.0

    def mujoco(self) -> tuple:
        return self.physics.model.ptr, self.physics.data.ptr

    def render(self, height: int, width: int) -> np.ndarray:
        return self.physics.render(height, width, camera_id=0)

    def return_scale(self) -> tuple[float, float]:
        """DMC's rewards lie in [0, 1] per control step."""
        return 0.0, float(self.episode_steps)

    def rng_state(self) -> list:
        name, keys, pos, has_gauss, cached = self.dm.task.random.get_state()
        return [name, torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss), float(cached)]

    def set_rng_state(self, state: list) -> None:
        name, keys, pos, has_gauss, cached = state
        self.dm.task.random.set_state((name, keys.numpy().astype(np.uint32), pos, has_gauss, cached))
