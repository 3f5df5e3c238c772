"""Tasks of a user's own for tests/test_user_tasks.py (docs/tasks.md): entry points `user_envs:<name>`, importable
once tests/ is on sys.path. `point_mass` is a real (tiny) task; the others are wrong in one way each."""

from __future__ import annotations

import gymnasium as gym
import numpy as np


class PointMass(gym.Env):
    """A unit mass on a line, pushed towards 0: observation (x, v, t/length), action the force in [-1, 1], reward
    -x^2 - 0.1 a^2. No time limit of its own (the task YAML or DEFAULT_EPISODE_STEPS gives one)."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, length: int = 1000, dt: float = 0.1):
        self.length, self.dt = length, dt
        self.x = self.v = 0.0
        self.t = 0

    def _obs(self) -> np.ndarray:
        return np.array([self.x, self.v, self.t / self.length], np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.v, self.t = float(self.np_random.uniform(-1, 1)), 0.0, 0
        return self._obs(), {}

    def step(self, action):
        a = float(np.clip(np.asarray(action, np.float32).reshape(-1)[0], -1, 1))
        self.v += a * self.dt
        self.x += self.v * self.dt
        self.t += 1
        return self._obs(), -(self.x**2) - 0.1 * a**2, abs(self.x) > 5, False, {}


def point_mass(length: int = 1000) -> gym.Env:
    return PointMass(length)


def point_mass_b() -> gym.Env:  # the same task under another name (env_spec caches by name)
    return PointMass()


def inverted_pendulum(**kwargs) -> gym.Env:
    """A MuJoCo environment under an entry point of the user's (the sim node can snapshot it)."""
    return gym.make("InvertedPendulum-v5", **kwargs)


class Images(PointMass):
    """A (2, 3) Box observation: flattened to 6 by make_user_env."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (2, 3), np.float32)

    def _obs(self) -> np.ndarray:
        return np.tile(super()._obs(), (2, 1))


NOT_CALLABLE = 3


def raises() -> gym.Env:
    raise RuntimeError("no robot here")


def not_an_env() -> dict:
    return {"observation": 3}


def discrete_actions() -> gym.Env:
    env = PointMass()
    env.action_space = gym.spaces.Discrete(3)
    return env


def discrete_observations() -> gym.Env:
    env = PointMass()
    env.observation_space = gym.spaces.Discrete(5)
    return env


def unbounded_actions() -> gym.Env:
    env = PointMass()
    env.action_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)
    return env
