"""Reward and termination functions for the stand-in robot's tasks, named in a robot YAML as `module:function`
(`episode.termination: dac_ros.robot.tasks:inverted_pendulum_terminated`). They read the bridge's assembled
observation, so they hold for the observation orders of the configs beside this module (configs/*.yaml), which
are the Gymnasium tasks' own orders. A user's own go in any importable module with the same signatures:

    reward(obs, action, next_obs) -> float
    termination(next_obs) -> bool
"""

from __future__ import annotations

import numpy as np


def inverted_pendulum_terminated(next_obs: np.ndarray) -> bool:
    """InvertedPendulum-v5's termination: the pole more than 0.2 rad from upright, or a non-finite state
    (observation: slider and hinge positions, then their velocities)."""
    return bool(not np.isfinite(next_obs).all() or abs(float(next_obs[1])) > 0.2)


def inverted_pendulum_reward(obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray) -> float:
    """InvertedPendulum-v5's reward: 1 for each step that ends with the pole up."""
    return float(not inverted_pendulum_terminated(next_obs))


def hopper_terminated(next_obs: np.ndarray) -> bool:
    """Hopper-v5's termination (not healthy): observation rootz, rooty, thigh, leg, foot, then the six
    velocities (clipped to +-10). Healthy: every value but rootz within +-100, rootz above 0.7, |rooty| below 0.2."""
    z, angle = float(next_obs[0]), float(next_obs[1])
    state_ok = bool(np.all(np.abs(next_obs[1:]) < 100.0))
    return not (state_ok and z > 0.7 and abs(angle) < 0.2)
