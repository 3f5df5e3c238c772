"""Loading a demonstration set D_E from a file: a rosbag2 MCAP bag (directory or .mcap, see
dac_ros.bags) or an .npz of arrays (obs, actions, next_obs, rewards, dones, episode_ids; read with
allow_pickle=False).

This module imports dac_ros.bags, never the reverse: `DemonstrationError`, the base of every bag error, is
defined in dac_ros.bags.errors and re-exported here."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dac_ros.bags import DemonstrationError, read_demonstrations
from dac_ros.types import Demonstrations

__all__ = ["DemonstrationError", "load_demonstrations", "save_npz"]


def load_demonstrations(
    path: str | Path,
    obs_dim: int | None = None,
    act_dim: int | None = None,
    trajectories: int = 0,
    task: str | None = None,
) -> Demonstrations:
    """D_E from `path`, checked against the task's dims (and, for bags, its name); the first
    `trajectories` trajectories (all when 0)."""
    path = Path(path)
    if not path.exists():
        raise DemonstrationError(f"{path}: no such demonstration file or bag")
    if path.suffix == ".npz":
        demos = _load_npz(path)
    else:
        demos = read_demonstrations(path, task=task)
    if obs_dim is not None and demos.obs.shape[1] != obs_dim:
        raise DemonstrationError(f"{path}: observations have {demos.obs.shape[1]} dims, the task has {obs_dim}")
    if act_dim is not None and demos.actions.shape[1] != act_dim:
        raise DemonstrationError(f"{path}: actions have {demos.actions.shape[1]} dims, the task has {act_dim}")
    return demos.first_trajectories(trajectories)


def _load_npz(path: Path) -> Demonstrations:
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in ("obs", "actions", "next_obs", "rewards", "dones", "episode_ids")}
            returns = dict(zip(z["return_ids"].tolist(), z["returns"].tolist())) if "returns" in z else {}
    except KeyError as e:
        raise DemonstrationError(f"{path}: missing array {e}") from None
    except (ValueError, OSError) as e:
        raise DemonstrationError(f"{path}: unreadable ({e})") from None
    try:
        return Demonstrations(
            **{k: (v.astype(np.float32) if k != "episode_ids" else v.astype(np.int64)) for k, v in arrays.items()},
            returns=returns,
        )
    except ValueError as e:
        raise DemonstrationError(f"{path}: {e}") from None


def save_npz(path: str | Path, demos: Demonstrations) -> None:
    ids = sorted(demos.returns)
    np.savez_compressed(
        path,
        obs=demos.obs,
        actions=demos.actions,
        next_obs=demos.next_obs,
        rewards=demos.rewards,
        dones=demos.dones,
        episode_ids=demos.episode_ids,
        return_ids=np.array(ids, dtype=np.int64),
        returns=np.array([demos.returns[i] for i in ids], dtype=np.float64),
    )
