"""Environments: the paper's five MuJoCo tasks (Gymnasium -v5) with the delayed sparse reward.

Delayed reward (Section 5.1, lirpg semantics): the reward is accumulated over N=10 steps and paid at the
end of each window; a partial window is paid on the episode's last step (termination or truncation).
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from dac_ros.tasks import (
    DEFAULT_EPISODE_STEPS,
    TASKS,
    TEST_TASKS,
    add_cwd_to_path,
    is_entry_point,
    is_user_task,
    task_settings,
    unknown_task,
)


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
    """`task` with the delayed reward of window `reward_delay` (<= 1: dense); a user task through `make_user_env`.
    Unknown tasks: ValueError."""
    if is_user_task(task):
        env = make_user_env(task, **kwargs)
    else:
        if task not in TASKS and task not in TEST_TASKS:
            raise unknown_task(task)
        env = gym.make(task, **kwargs)
    return DelayedReward(env, reward_delay) if reward_delay > 1 else TrueReward(env)


def entry_point(task: str) -> Callable[..., Any]:
    """The callable of `package.module:callable` (imported as `tasks.add_cwd_to_path` says); ValueError naming
    what is wrong: not an entry point, not importable, no such attribute, not callable."""
    if not is_entry_point(task):
        raise ValueError(f"task {task!r}: expected an entry point package.module:callable (dotted Python names)")
    module_name, _, attr = task.partition(":")
    add_cwd_to_path()
    try:
        obj: Any = importlib.import_module(module_name)
    except Exception as e:  # the user's module: any error on import is its own
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        raise ValueError(
            f"task {task}: module {module_name} is not importable ({type(e).__name__}: {first}; "
            f"searched PYTHONPATH, the installed packages and the current directory)"
        ) from None
    for i, part in enumerate(attr.split(".")):
        if not hasattr(obj, part):
            owner = ".".join([module_name, *attr.split(".")[:i]])
            raise ValueError(f"task {task}: {owner} has no attribute {part!r}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise ValueError(f"task {task}: {module_name}.{attr} is a {type(obj).__name__}, not callable")
    return obj


def _box_space(env: gym.Env, task: str, what: str, space: gym.Space) -> gym.spaces.Box:
    """`space` (the env's observation or action space) as the Box it must be; ValueError (the env closed) if not."""
    if not isinstance(space, gym.spaces.Box):
        env.close()
        raise ValueError(f"task {task}: its {what} space is {space!r}, not a gymnasium.spaces.Box")
    return space


def _has_time_limit(env: gym.Env) -> bool:
    while True:
        if isinstance(env, gym.wrappers.TimeLimit):
            return True
        if not isinstance(env, gym.Wrapper):
            return False
        env = env.env


def make_user_env(task: str, **kwargs) -> gym.Env:
    """A user task's environment (docs/tasks.md): its entry point called (or gymnasium.make for a Gymnasium id) with
    the YAML's env_kwargs and `kwargs`, checked (a gymnasium.Env with Box observation and action spaces, finite action
    bounds), observations flattened, and a time limit: the YAML's max_episode_steps, else the environment's own, else
    tasks.DEFAULT_EPISODE_STEPS. ValueError with the one line that says what is wrong."""
    settings = task_settings(task)
    kwargs = {**settings.get("env_kwargs", {}), **kwargs}
    limit = settings.get("max_episode_steps")
    if is_entry_point(task):
        make = entry_point(task)
        try:
            env = make(**kwargs)
        except Exception as e:  # the user's code: whatever it raises is reported in one line
            raise ValueError(f"task {task}: calling it raised {type(e).__name__}: {e}") from None
        if not isinstance(env, gym.Env):
            raise ValueError(f"task {task}: it returned a {type(env).__name__}, not a gymnasium.Env")
    else:
        try:
            env = gym.make(task, **kwargs, **({"max_episode_steps": limit} if limit else {}))
        except Exception as e:  # a registered id whose dependencies are missing, a bad keyword, ...
            raise ValueError(f"task {task}: gymnasium.make raised {type(e).__name__}: {e}") from None
    obs_space = _box_space(env, task, "observation", env.observation_space)
    act_space = _box_space(env, task, "action", env.action_space)
    low, high = act_space.low, act_space.high
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(low < high)):
        env.close()
        raise ValueError(f"task {task}: its action bounds must be finite with low < high (low {low}, high {high})")
    if len(obs_space.shape) != 1:
        env = gym.wrappers.FlattenObservation(env)
    if is_entry_point(task) and (limit or not _has_time_limit(env)):
        env = gym.wrappers.TimeLimit(env, limit or DEFAULT_EPISODE_STEPS)
    return env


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
                raise ValueError(
                    f"EnvSpec {self.task or '(synthetic)'}: {name} has {bound.size} values, act_dim is {self.act_dim}"
                )
            bound.flags.writeable = False
            object.__setattr__(self, name, bound)

    @classmethod
    def of_env(cls, env: gym.Env, task: str = "") -> EnvSpec:
        """The spec of a Box-Box environment."""
        obs_space, act_space = env.observation_space, env.action_space
        if not isinstance(act_space, gym.spaces.Box) or not isinstance(obs_space, gym.spaces.Box):
            raise ValueError(f"{task or 'environment'}: only Box observation and action spaces are supported")
        return cls(int(np.prod(obs_space.shape)), int(np.prod(act_space.shape)), act_space.low, act_space.high, task)

    def dims(self) -> tuple[int, int, np.ndarray, np.ndarray]:
        """(obs_dim, act_dim, action_low, action_high)."""
        return self.obs_dim, self.act_dim, self.action_low, self.action_high


@functools.cache
def checkpointable(task: str) -> bool:
    """Whether a run of `task` can be checkpointed: its environment is a MuJoCo one (dac_ros.run.simloop saves its
    qpos/qvel state). A user task's may not be (docs/tasks.md)."""
    env = make_env(task, 1)
    try:
        return hasattr(env.unwrapped, "data") and hasattr(env.unwrapped, "set_state")
    finally:
        env.close()


@functools.cache
def env_spec(task: str) -> EnvSpec:
    """The EnvSpec of `task`, read once from a throwaway instance (unknown tasks: ValueError)."""
    env = make_env(task, 1)
    try:
        return EnvSpec.of_env(env, task)
    finally:
        env.close()
