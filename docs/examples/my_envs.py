"""A Gymnasium environment of your own: importing this module registers it as Cliff-v0."""

import gymnasium as gym
import numpy as np


class Cliff(gym.Env):
    """Walk away from a cliff edge at x = 1: each step moves x by the action and pays 1; a step past
    the edge ends the episode (terminated), so a start near it can end at the first step."""

    def __init__(self) -> None:
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(1,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-0.5, 0.5, shape=(1,), dtype=np.float32)
        self.x = 0.0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)  # the harness sets np_random itself and passes no seed
        self.x = float(self.np_random.uniform(0.0, 0.9))
        return np.array([self.x], dtype=np.float32), {}

    def step(self, action):
        self.x += float(action[0])
        return np.array([self.x], dtype=np.float32), 1.0, self.x > 1.0, False, {}


gym.register(id="Cliff-v0", entry_point=Cliff)
