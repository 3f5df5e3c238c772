"""Typed data that moves between the pieces of the system (and, converted, over DDS)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

if TYPE_CHECKING:  # torch only for annotations: tools that read bags need not import it
    import torch


@dataclass
class Transition:
    """One environment step (the library twin of dac_msgs/Transition)."""

    seq: int
    actor_id: str
    episode_id: int
    step: int
    policy_version: int
    task: str
    obs: np.ndarray
    action: np.ndarray
    reward: float
    """Delayed (sparse) reward: the only reward a learner may use."""
    true_reward: float
    """Undelayed reward, for reporting only."""
    next_obs: np.ndarray
    terminated: bool
    truncated: bool


TRANSITION_WIRE: tuple[tuple[str, str], ...] = (
    ("seq", "uint64"),
    ("actor_id", "string"),
    ("episode_id", "int64"),
    ("step", "uint32"),
    ("policy_version", "uint64"),
    ("task", "string"),
    ("obs", "float32[]"),
    ("action", "float32[]"),
    ("reward", "float32"),
    ("true_reward", "float32"),
    ("next_obs", "float32[]"),
    ("terminated", "bool"),
    ("truncated", "bool"),
)
"""The one wire table of Transition: (field, ROS type) in msgs/msg/Transition.msg order. The ROS conversion
(dac_ros.ros.convert), the CDR codec of the bags (dac_ros.bags.cdr, schema.TRANSITION_FIELDS) and the sim's JSON log
(dac_ros.link.store) are derived from it; a new field is this table, the dataclass above, the .msg and the code
that fills it (tests/test_wire.py checks the four agree)."""


class Batch(NamedTuple):
    """A sampled batch of replay (or demonstration) transitions as tensors on the learner's device."""

    obs: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    next_obs: torch.Tensor
    dones: torch.Tensor
    """1.0 where next_obs is terminal (terminated, not truncated)."""


@dataclass
class Demonstrations:
    """Expert state-action pairs D_E (Section 3.2), grouped into trajectories."""

    obs: np.ndarray
    actions: np.ndarray
    next_obs: np.ndarray
    rewards: np.ndarray
    """Rewards as recorded (delayed when recorded through the delayed sim); used by DDPGfD only."""
    dones: np.ndarray
    episode_ids: np.ndarray
    returns: dict[int, float] = field(default_factory=dict)
    """True return of each trajectory, keyed by episode id."""

    def __post_init__(self):
        n = len(self.obs)
        for name in ("actions", "next_obs", "rewards", "dones", "episode_ids"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"Demonstrations.{name} has {len(getattr(self, name))} rows, obs has {n}")

    def __len__(self) -> int:
        return len(self.obs)

    @property
    def n_trajectories(self) -> int:
        return len(np.unique(self.episode_ids))

    def first_trajectories(self, k: int) -> Demonstrations:
        """The first `k` trajectories (in episode-id order); all of them when k <= 0."""
        ids = np.unique(self.episode_ids)
        if k <= 0 or k >= len(ids):
            return self
        keep = np.isin(self.episode_ids, ids[:k])
        return Demonstrations(
            self.obs[keep],
            self.actions[keep],
            self.next_obs[keep],
            self.rewards[keep],
            self.dones[keep],
            self.episode_ids[keep],
            {i: r for i, r in self.returns.items() if i in set(ids[:k].tolist())},
        )

    @staticmethod
    def from_transitions(transitions: list[Transition]) -> Demonstrations:
        if not transitions:
            raise ValueError("no demonstration transitions")
        ep = np.array([t.episode_id for t in transitions], dtype=np.int64)
        returns: dict[int, float] = {}
        for t in transitions:
            returns[t.episode_id] = returns.get(t.episode_id, 0.0) + float(t.true_reward)
        return Demonstrations(
            obs=np.stack([t.obs for t in transitions]).astype(np.float32),
            actions=np.stack([t.action for t in transitions]).astype(np.float32),
            next_obs=np.stack([t.next_obs for t in transitions]).astype(np.float32),
            rewards=np.array([t.reward for t in transitions], dtype=np.float32),
            dones=np.array([t.terminated for t in transitions], dtype=np.float32),
            episode_ids=ep,
            returns=returns,
        )
