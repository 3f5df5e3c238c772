"""Typed data that moves between the pieces of the system (and, converted, over DDS)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

if TYPE_CHECKING:  # torch only for annotations: tools that read bags need not import it
    import torch


class Header(NamedTuple):
    """The library twin of std_msgs/Header: when (and where) a message's data was taken."""

    stamp_ns: int = 0
    """Nanoseconds: the robot's stamp (ROS time) on the robot path, the simulated time in the sim; 0 for none."""
    frame_id: str = ""


NO_HEADER = Header()


def stamp_ns(seconds: float) -> int:
    """A stamp in seconds as integer nanoseconds (Header.stamp_ns)."""
    return int(round(seconds * 1e9))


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
    header: Header = NO_HEADER
    """Stamp of s_t: the robot's observation stamp, or the sim's simulated time; NO_HEADER in bags recorded before
    the header."""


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
    ("header", "std_msgs/Header"),
)
"""The one wire table of Transition: (field, ROS type) in msgs/msg/Transition.msg order. The ROS conversion
(dac_ros.ros.convert), the CDR codec of the bags (dac_ros.bags.cdr, schema.TRANSITION_FIELDS) and the sim's JSON log
(dac_ros.link.store) are derived from it; a new field is this table, the dataclass above, the .msg and the code
that fills it (tests/test_wire.py checks the four agree). The header is the last field (of the dataclass, which
gives it a default, and of the .msg): the fields before it keep the CDR offsets of the bags recorded without it, and
`seq` stays the message's first field."""

TRANSITION_WIRE_NO_HEADER = TRANSITION_WIRE[:-1]
"""dac_msgs/Transition as recorded before the header (the shipped bags/*/): the same fields without it."""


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
