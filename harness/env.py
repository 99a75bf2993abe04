"""The environment interface the loop, evaluation, recording and report use, and the one place that
turns a task's name into an environment of its backend (docs/environments.md).

A task is named `domain-task` (a DeepMind Control task, `harness.dmc`) or `gym:<id>` (a Gymnasium
environment, `harness.gymenv`). Agents act in [-1, 1]; an environment maps their actions onto its
own bounds. The harness counts each episode's control steps itself, so that the end of an episode
by time is a *truncation* (targets bootstrap through it) and only the task's own end is *terminal*.
"""

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from harness import workdir
from harness.errors import UserError

GYM_PREFIX = "gym:"


@dataclass
class Step:
    obs: np.ndarray
    reward: float
    terminal: bool
    truncated: bool

    @property
    def last(self) -> bool:
        return self.terminal or self.truncated


class Env(ABC):
    """One task's episodes as flat float32 observations and actions in [-1, 1].

    A backend sets `task`, `obs_dim`, `act_dim`, `low` and `high` (the task's own action bounds),
    `control_timestep` (simulated seconds of one control step) and implements `_reset`,
    `_control_step`, `rng_state` and `set_rng_state`; `episode_steps` (the time limit, in control
    steps), `action_repeat` and `t` (control steps into the episode) are kept here; `check` and
    `seeded` are how `check_task` and `make` reach the backend. `mujoco`,
    `render` and `return_scale` are optional capabilities: a backend without them keeps these.
    """

    # Whether episodes can end before the time limit, at different steps for the seeds of a group,
    # which then truncates them where a checkpoint is due (`RunGroup.collect`).
    ends_early: bool
    task: str
    obs_dim: int
    act_dim: int
    low: np.ndarray
    high: np.ndarray
    control_timestep: float

    def __init__(self, episode_steps: int, action_repeat: int) -> None:
        self.episode_steps, self.action_repeat = episode_steps, action_repeat
        self.t = 0

    @classmethod
    @abstractmethod
    def check(cls, task: str) -> None:
        """Raise a UserError where this backend has no task `task`, or cannot make it here."""

    @classmethod
    @abstractmethod
    def seeded(cls, task: str, seed: int, purpose: str, episode_steps: int, action_repeat: int) -> "Env":
        """The task with its initial states drawn from the stream (seed, purpose) of `harness.seeding`."""

    @abstractmethod
    def _reset(self) -> np.ndarray:
        """A new episode's first observation."""

    @abstractmethod
    def _control_step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool]:
        """One control step of an action in the task's bounds: (observation, reward, episode over, terminal)."""

    @abstractmethod
    def rng_state(self) -> list:
        """State of the random generator the task draws its initial states from: at an episode
        boundary it is all the env holds. Plain types and tensors only, so checkpoints load with
        `torch.load(weights_only=True)`."""

    @abstractmethod
    def set_rng_state(self, state: list) -> None:
        """Take back a state of `rng_state`."""

    def reset(self) -> np.ndarray:
        self.t = 0
        return self._reset()

    def step(self, action: np.ndarray) -> Step:
        """Apply `action` (in [-1, 1]) for `action_repeat` control steps, summing their rewards."""
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (self.act_dim,) or not np.all(np.abs(action) <= 1.0):
            raise ValueError(f"{self.task}: action must have shape ({self.act_dim},) within [-1, 1], got {action}")
        scaled = self.low + (action + 1.0) * 0.5 * (self.high - self.low)
        reward, terminal, over = 0.0, False, False
        for _ in range(self.action_repeat):
            obs, r, over, terminal = self._control_step(scaled)
            reward += r
            self.t += 1
            if over:
                break
        truncated = not terminal and (over or self.t >= self.episode_steps)
        return Step(obs, reward, terminal, truncated)

    def idle(self) -> bool:
        """Let a step's time pass without simulating (a diverged seed keeps its place in its group's
        lockstep); returns whether the episode's time is up."""
        self.t += self.action_repeat
        return self.t >= self.episode_steps

    def mujoco(self) -> tuple | None:
        """(mujoco.MjModel, mujoco.MjData) of the simulation the episodes play in, for a recording's
        3D scene; None where the task is not simulated by MuJoCo."""
        return None

    def render(self, height: int, width: int) -> np.ndarray:
        """An RGB camera frame `[height, width, 3]` of the current state; raises where it cannot."""
        raise RuntimeError(f"{self.task} renders no camera frames")

    def return_scale(self) -> tuple[float, float] | None:
        """(lowest, highest) return an episode can have, which config.json records for a report's
        normalisation of a task without published anchors; None where the returns are unbounded."""
        return None


def backend(task: str) -> type[Env]:
    """The class of the task's backend: Gymnasium's for a `gym:` name, else DeepMind Control's
    (whose `check` refuses a name it does not have)."""
    if task.startswith(GYM_PREFIX):
        from harness.gymenv import GymEnv
        return GymEnv
    from harness.dmc import DmcEnv
    return DmcEnv


def gym_name(task: str) -> tuple[str, str]:
    """(module, id) of a task `gym:<module>:<id>`, ('', id) of `gym:<id>`; any other spelling (an
    empty module or id, a ':' more) is a UserError that says so, before anything is imported or made:
    `gymnasium.make` would take an empty module for one to import."""
    parts = task.removeprefix(GYM_PREFIX).split(":")
    if len(parts) > 2 or not all(parts):
        raise UserError(f"task {task!r} is misspelled: a Gymnasium task is gym:ID or gym:MODULE:ID, "
                        "e.g. gym:HalfCheetah-v5 or gym:my_envs:Cliff-v0")
    return ("", parts[0]) if len(parts) == 1 else (parts[0], parts[1])


def check_task(task: str) -> str:
    """`task`, which the user names (`--tasks`, a suite file, `--task`), where its backend knows it
    (`dmc` by its list of tasks, `gymenv` by Gymnasium's registry), else a UserError that says what
    is wrong. A module the task names (`gym:<module>:<id>`) may then be imported, and found in the
    working directory (`harness.workdir`); a task read from a results folder goes to `make` unnamed."""
    if task.startswith(GYM_PREFIX) and (module := gym_name(task)[0]):
        workdir.name(module)
    backend(task).check(task)
    return task


def make(task: str, seed: int, purpose: str, episode_steps: int = 1000, action_repeat: int = 1) -> Env:
    """The task's environment, its initial states drawn from the random stream (seed, purpose) of
    `harness.seeding`."""
    return backend(task).seeded(task, seed, purpose, episode_steps, action_repeat)
