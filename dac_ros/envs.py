"""Environments: the paper's five MuJoCo tasks (Gymnasium -v5) with the delayed sparse reward.

Delayed reward (Section 5.1, lirpg semantics): the reward is accumulated over N=10 steps and paid at the
end of each window; a partial window is paid on the episode's last step (termination or truncation).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from dac_ros.config import task_spec


class DelayedReward(gym.Wrapper):
    """Pays the sum of the last `delay` rewards every `delay` steps, and any remainder on the last step.

    info['true_reward'] carries the undelayed reward of the step (for reporting only)."""

    def __init__(self, env: gym.Env, delay: int = 10):
        super().__init__(env)
        if delay < 1:
            raise ValueError(f"reward delay must be >= 1, got {delay}")
        self.delay = int(delay)
        self._accumulated = 0.0
        self._steps = 0

    def reset(self, **kwargs):
        self._accumulated, self._steps = 0.0, 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        info["true_reward"] = float(reward)
        self._accumulated += float(reward)
        self._steps += 1
        if self._steps % self.delay == 0 or terminated or truncated:
            paid, self._accumulated = self._accumulated, 0.0
        else:
            paid = 0.0
        return obs, paid, terminated, truncated, info


class TrueReward(gym.Wrapper):
    """The dense reward, with info['true_reward'] set like DelayedReward does (delay 1)."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        info["true_reward"] = float(reward)
        return obs, reward, terminated, truncated, info


def make_env(task: str, reward_delay: int = 10, **kwargs) -> gym.Env:
    """`task` with the delayed reward of window `reward_delay` (<= 1: dense). Unknown tasks: ValueError."""
    task_spec(task)  # clear error for unknown task names
    env = gym.make(task, **kwargs)
    return DelayedReward(env, reward_delay) if reward_delay > 1 else TrueReward(env)


@dataclass(frozen=True, eq=False)
class EnvSpec:
    """What the learning side needs to know of a task's environment: sizes and action bounds."""

    obs_dim: int
    """Size of the (flattened) observation."""
    act_dim: int
    """Size of the action."""
    action_low: np.ndarray
    """Lower action bounds (float32, read-only)."""
    action_high: np.ndarray
    """Upper action bounds (float32, read-only)."""
    task: str = ""
    """Task id; empty for a synthetic spec (tests)."""

    def __post_init__(self):
        for name in ("action_low", "action_high"):
            bound = np.array(getattr(self, name), dtype=np.float32).reshape(-1)
            if bound.shape != (self.act_dim,):
                raise ValueError(f"EnvSpec {self.task or '(synthetic)'}: {name} has {bound.size} values, "
                                 f"act_dim is {self.act_dim}")
            bound.flags.writeable = False
            object.__setattr__(self, name, bound)

    @classmethod
    def of_env(cls, env: gym.Env, task: str = "") -> EnvSpec:
        """The spec of a Box-Box environment."""
        obs_space, act_space = env.observation_space, env.action_space
        if not isinstance(act_space, gym.spaces.Box) or not isinstance(obs_space, gym.spaces.Box):
            raise ValueError(f"{task or 'environment'}: only Box observation and action spaces are supported")
        return cls(int(np.prod(obs_space.shape)), int(np.prod(act_space.shape)), act_space.low, act_space.high,
                   task)

    def dims(self) -> tuple[int, int, np.ndarray, np.ndarray]:
        """(obs_dim, act_dim, action_low, action_high)."""
        return self.obs_dim, self.act_dim, self.action_low, self.action_high


@functools.cache
def env_spec(task: str) -> EnvSpec:
    """The EnvSpec of `task`, read once from a throwaway instance (unknown tasks: ValueError)."""
    env = make_env(task, 1)
    try:
        return EnvSpec.of_env(env, task)
    finally:
        env.close()

