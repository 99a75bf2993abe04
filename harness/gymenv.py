"""Gymnasium environments behind the environment interface (`harness.env`), named `gym:<id>`.

Any registered environment with a bounded continuous (Box) action space and a Box observation
space. The harness's `episode_steps` replaces the registered time limit, so that an episode that
ends by time ends at the same step for Gymnasium's TimeLimit and for `Env`: a truncation, while
Gymnasium's `terminated` is terminal. The initial states come from a generator of our own streams
(`seeding.env_generator`), set as the environment's `np_random` and never reseeded through
`reset(seed=...)`.
"""

import atexit
import importlib
import json
from functools import cache

import numpy as np

from harness import gl, seeding, workdir
from harness.env import GYM_PREFIX, Env, gym_name
from harness.errors import UserError, unknown


@cache
def gymnasium():
    """The gymnasium module, imported after MUJOCO_GL is chosen (`harness.gl`): its MuJoCo
    environments import mujoco, which reads MUJOCO_GL once."""
    gl.import_suite()
    import gymnasium
    return gymnasium


def env_id(task: str) -> str:
    """'gym:Hopper-v5' -> 'Hopper-v5', where Gymnasium registers that id; a UserError where it does not.

    'gym:module:Name-v0' imports `module` first, as `gymnasium.make` does, for an environment that
    module registers. An id with a namespace (`ns/Name-v0`) is refused: the task names a results folder.
    """
    module, registered = gym_name(task)
    gym = gymnasium()
    name = task.removeprefix(GYM_PREFIX)
    if "/" in name:
        raise UserError(f"task {task!r}: a Gymnasium id with a namespace cannot name a results folder; register "
                        "the environment under an id without '/'")
    if module:
        if not workdir.named(module):
            raise UserError(f"task {task!r} names the module {module}, which the harness imports only for a task you "
                            f"name (run's --tasks or suite, record's --task, evaluate's --tasks, --env-code {module}): "
                            "a results folder cannot choose code to import")
        try:
            importlib.import_module(module)
        except Exception as e:
            raise UserError(f"task {task!r}: cannot import {module}: {type(e).__name__}: {e}".splitlines()[0]) from None
    if registered not in gym.registry:
        # Whether an environment's actions are continuous shows only once it is made (LunarLander-v3 and
        # LunarLanderContinuous-v3 are one class), and making each would need every extra: the list is
        # what is registered, said to be so, less the ids with a namespace, refused above.
        message = unknown("Gymnasium environment", registered, sorted(i for i in gym.registry if "/" not in i),
                          listed="registered")
        raise UserError(f"task {task!r}: {message}; the harness takes only those with continuous (Box) actions")
    if module and str(gym.registry[registered].entry_point).startswith("gymnasium."):
        # Any module makes the same environment here (gym:os:Hopper-v5): one environment, one name, one folder.
        raise UserError(f"task {task!r}: {registered} is one of Gymnasium's own environments, which need no module: "
                        f"name it gym:{registered}")
    return name


def box(space, what: str, task: str):
    """`space` where it is a Box, else a UserError that says what it is."""
    spaces = gymnasium().spaces
    if not isinstance(space, spaces.Box):
        raise UserError(f"{task}: its {what} space is {space}, not a Box: the harness's agents take flat "
                        "continuous observations and actions")
    return space


@cache
def checked(task: str) -> None:
    GymEnv(task, np.random.default_rng(0), 1, 1).gym.close()


class GymEnv(Env):
    """One Gymnasium environment; observations flattened to float32, actions rescaled onto its Box."""

    ends_early = True  # Hopper, Walker2d, Ant and Humanoid terminate when they fall

    def __init__(self, task: str, generator: np.random.Generator, episode_steps: int = 1000,
                 action_repeat: int = 1) -> None:
        super().__init__(episode_steps, action_repeat)
        gym, name = gymnasium(), env_id(task)
        try:
            self.gym = gym.make(name, max_episode_steps=episode_steps, disable_env_checker=True)
        except Exception as e:  # a missing extra (mujoco, box2d) or the user's own code failing
            raise UserError(f"{task} cannot be made here: {type(e).__name__}: {e}".splitlines()[0]) from None
        self.task = task
        actions = box(self.gym.action_space, "action", task)
        self.low, self.high = actions.low.astype(np.float64), actions.high.astype(np.float64)
        if not (np.isfinite(self.low).all() and np.isfinite(self.high).all()):
            raise UserError(f"{task}: its action space {actions} is unbounded: the harness scales actions in "
                            "[-1, 1] onto finite bounds")
        self.act_dim = int(np.prod(actions.shape))
        self.obs_dim = int(np.prod(box(self.gym.observation_space, "observation", task).shape))
        self.control_timestep = float(getattr(self.gym.unwrapped, "dt", 1.0))
        self.gym.unwrapped.np_random = generator
        self.camera = None

    @classmethod
    def check(cls, task: str) -> None:
        """Make the environment once: a missing extra or a discrete action space shows at once,
        not in a worker once training starts."""
        checked(task)

    @classmethod
    def seeded(cls, task: str, seed: int, purpose: str, episode_steps: int, action_repeat: int) -> "GymEnv":
        return cls(task, seeding.env_generator(seed, purpose), episode_steps, action_repeat)

    def _reset(self) -> np.ndarray:
        obs, _ = self.gym.reset()
        return np.asarray(obs, dtype=np.float32).reshape(-1)

    def _control_step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool]:
        obs, reward, terminated, truncated, _ = self.gym.step(action.reshape(self.gym.action_space.shape))
        return np.asarray(obs, dtype=np.float32).reshape(-1), float(reward), terminated or truncated, bool(terminated)

    def mujoco(self) -> tuple | None:
        """The model and data of a MuJoCo environment (`env.unwrapped.model`, `.data`)."""
        u = self.gym.unwrapped
        return (u.model, u.data) if hasattr(u, "model") and hasattr(u, "data") else None

    def render(self, height: int, width: int) -> np.ndarray:
        """A frame from the camera Gymnasium's own MuJoCo renderer uses (its tracking camera)."""
        own = getattr(self.gym.unwrapped, "mujoco_renderer", None)
        if own is None:
            raise RuntimeError(f"{self.task} is not one of Gymnasium's MuJoCo environments: no camera frames")
        if self.camera is None or (self.camera.height, self.camera.width) != (height, width):
            from gymnasium.envs.mujoco.mujoco_rendering import MujocoRenderer
            model, data = self.mujoco()
            model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
            model.vis.global_.offheight = max(model.vis.global_.offheight, height)
            self.camera = MujocoRenderer(model, data, own.default_cam_config, width, height,
                                         camera_id=own.camera_id)
            frame = self.camera.render("rgb_array")
            # Registered after the first frame, whose GL context registers the end of its display:
            # exit handlers run last first, so the context is freed while the display lives.
            atexit.register(self.camera.close)
            return frame
        return self.camera.render("rgb_array")

    def return_scale(self) -> tuple[float, float] | None:
        """The `return_scale` (lowest, highest return of an episode) an environment of your own may
        declare as an attribute; Gymnasium's own declare none, their returns being unbounded."""
        scale = getattr(self.gym.unwrapped, "return_scale", None)
        return None if scale is None else (float(scale[0]), float(scale[1]))

    def rng_state(self) -> list:
        """The generator's state as JSON text: PCG64's 128-bit integers do not fit a tensor."""
        return [json.dumps(self.gym.unwrapped.np_random.bit_generator.state)]

    def set_rng_state(self, state: list) -> None:
        self.gym.unwrapped.np_random.bit_generator.state = json.loads(state[0])
