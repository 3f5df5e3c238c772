"""The environments: the delayed reward (lirpg semantics) and the task check of make_env."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from dac_ros.envs import DelayedReward, make_env


class ScriptedEnv(gym.Env):
    """Reward t+1 at step t; terminates after `length` steps."""

    observation_space = gym.spaces.Box(-1, 1, (1,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

    def __init__(self, length: int):
        self.length, self.t = length, 0

    def reset(self, seed=None, options=None):
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.zeros(1, np.float32), float(self.t), self.t == self.length, False, {}


@pytest.mark.parametrize("length", [23, 20, 7])
def test_delayed_reward_pays_each_window_and_the_partial_last(length):
    env = DelayedReward(ScriptedEnv(length), delay=10)
    env.reset()
    paid, true = [], []
    for _ in range(length):
        _, r, term, trunc, info = env.step(np.zeros(1))
        paid.append(r)
        true.append(info["true_reward"])
    expected = [0.0] * length
    for end in list(range(10, length + 1, 10)) + [length]:
        start = (end - 1) // 10 * 10
        expected[end - 1] = float(sum(range(start + 1, end + 1)))
    assert paid == expected
    assert sum(paid) == sum(true) == length * (length + 1) / 2
    assert term


def test_delayed_reward_pays_on_truncation_and_resets_window():
    env = DelayedReward(gym.wrappers.TimeLimit(ScriptedEnv(100), max_episode_steps=13), delay=10)
    env.reset()
    rewards = [env.step(np.zeros(1))[1] for _ in range(13)]
    assert rewards[9] == 55.0 and rewards[12] == 11 + 12 + 13 and sum(rewards[10:12]) == 0
    env.reset()
    assert env.step(np.zeros(1))[1] == 0.0  # a new window after reset


def test_make_env_rejects_unknown_task():
    with pytest.raises(ValueError, match="unknown task 'Hopper-v9'"):
        make_env("Hopper-v9")
