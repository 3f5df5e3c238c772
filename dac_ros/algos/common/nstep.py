"""n-step returns from a stream of transitions: the windows DDPGfD's n-step TD loss and DAC's `n_step` target
(Eq. 10 with an n-step return, config.DACConfig.n_step) are built from.

A row enters a replay once its window of n transitions is complete, or at the end of its episode (termination: no
bootstrap; truncation, or a gap in the stream: bootstrap from the last next_obs). Rewards are the delayed ones, as
the sim sends them and as D_E recorded them."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

from dac_ros.types import Batch, Demonstrations, Transition


@dataclass
class StepRecord:
    """What the n-step builder keeps of one transition."""

    obs: np.ndarray
    action: np.ndarray
    reward: float
    next_obs: np.ndarray
    terminated: bool
    truncated: bool
    episode_id: int
    step: int

    def to_json(self) -> dict:
        return {
            "obs": self.obs.tolist(),
            "action": self.action.tolist(),
            "reward": self.reward,
            "next_obs": self.next_obs.tolist(),
            "terminated": self.terminated,
            "truncated": self.truncated,
            "episode_id": self.episode_id,
            "step": self.step,
        }

    @staticmethod
    def from_json(d: dict) -> StepRecord:
        return StepRecord(
            np.asarray(d["obs"], dtype=np.float32),
            np.asarray(d["action"], dtype=np.float32),
            float(d["reward"]),
            np.asarray(d["next_obs"], dtype=np.float32),
            bool(d["terminated"]),
            bool(d["truncated"]),
            int(d["episode_id"]),
            int(d["step"]),
        )


class NStepBuilder:
    """Turns a stream of transitions into replay rows with their n-step returns.

    A row is emitted when its window of n transitions is complete, or at the end of its episode
    (termination: no bootstrap; truncation, or a gap in the stream: bootstrap from the last next_obs)."""

    def __init__(self, n: int, gamma: float):
        if n < 1:
            raise ValueError(f"n_step must be >= 1, got {n}")
        self.n, self.gamma = n, gamma
        self.pending: deque[StepRecord] = deque()

    def push(self, rec: StepRecord) -> list[tuple]:
        rows: list[tuple] = []
        if self.pending:
            last = self.pending[-1]
            if rec.episode_id != last.episode_id or rec.step != last.step + 1:
                rows += self.flush()  # the stream skipped: cut the windows, bootstrapping from last.next_obs
        self.pending.append(rec)
        if rec.terminated or rec.truncated:
            rows += self.flush()
        elif len(self.pending) == self.n:
            rows.append(self.row(list(self.pending)))
            self.pending.popleft()
        return rows

    def flush(self) -> list[tuple]:
        window = list(self.pending)
        self.pending.clear()
        return [self.row(window[i:]) for i in range(len(window))]

    def row(self, window: list[StepRecord]) -> tuple:
        """(obs, action, r, s', d, sum_k gamma^k r_k, s_{t+n'}, d_{t+n'}, gamma^{n'}) of window[0]."""
        first, last = window[0], window[-1]
        n_reward = sum(self.gamma**k * w.reward for k, w in enumerate(window))
        return (
            first.obs,
            first.action,
            first.reward,
            first.next_obs,
            float(first.terminated),
            n_reward,
            last.next_obs,
            float(last.terminated),
            self.gamma ** len(window),
        )


def demonstration_records(demos: Demonstrations) -> list[StepRecord]:
    """D_E rows as a stream: a trajectory continues while the episode id stays, the previous row was not
    terminal and next_obs of a row is the obs of the next one; a trajectory that ends without a terminal
    row is treated as truncated (bootstrapped)."""
    records: list[StepRecord] = []
    segment, step = 0, 0
    for k in range(len(demos)):
        if k > 0:
            contiguous = (
                demos.episode_ids[k] == demos.episode_ids[k - 1]
                and not demos.dones[k - 1]
                and np.allclose(demos.next_obs[k - 1], demos.obs[k])
            )
            if contiguous:
                step += 1
            else:
                segment, step = segment + 1, 0
        records.append(
            StepRecord(
                np.asarray(demos.obs[k], dtype=np.float32),
                np.asarray(demos.actions[k], dtype=np.float32),
                float(demos.rewards[k]),
                np.asarray(demos.next_obs[k], dtype=np.float32),
                bool(demos.dones[k]),
                False,
                segment,
                step,
            )
        )
    return records


def record_of(t: Transition) -> StepRecord:
    """The StepRecord of one environment transition."""
    return StepRecord(
        np.asarray(t.obs, dtype=np.float32),
        np.asarray(t.action, dtype=np.float32),
        float(t.reward),
        np.asarray(t.next_obs, dtype=np.float32),
        bool(t.terminated),
        bool(t.truncated),
        int(t.episode_id),
        int(t.step),
    )


class NStep(NamedTuple):
    """The n-step part of a batch's rows: sum_{k<n'} gamma^k r_{t+k}, s_{t+n'}, d_{t+n'} and gamma^{n'}."""

    rewards: torch.Tensor
    next_obs: torch.Tensor
    dones: torch.Tensor
    discounts: torch.Tensor


def nstep_rows(batch: Batch, n: int, gamma: float) -> tuple[Batch, NStep]:
    """The rows of D_E (a Batch in recorded order) with their n-step returns. A trajectory continues while the
    previous row was not terminal and its next_obs is this row's obs (a Batch keeps no episode ids; two recorded
    trajectories that join exactly are read as one, which the shipped bags never do); a trajectory that ends
    without a terminal row is bootstrapped, as demonstration_records does."""
    obs, next_obs, dones = (t.cpu().numpy() for t in (batch.obs, batch.next_obs, batch.dones))
    actions, rewards = batch.actions.cpu().numpy(), batch.rewards.cpu().numpy()
    builder, rows, segment, step = NStepBuilder(n, gamma), [], 0, 0
    for k in range(obs.shape[0]):
        if k > 0:
            if not dones[k - 1] and np.array_equal(next_obs[k - 1], obs[k]):
                step += 1
            else:
                segment, step = segment + 1, 0
        rows += builder.push(
            StepRecord(obs[k], actions[k], float(rewards[k]), next_obs[k], bool(dones[k]), False, segment, step)
        )
    rows += builder.flush()
    dev = batch.obs.device
    col = lambda i: torch.as_tensor(np.stack([r[i] for r in rows]), dtype=torch.float32, device=dev)  # noqa: E731
    return Batch(col(0), col(1), col(2), col(3), col(4)), NStep(col(5), col(6), col(7), col(8))


def pending_state(builder: NStepBuilder, prefix: str) -> dict[str, torch.Tensor]:
    """The builder's open window as tensors (a checkpoint's part; `load_pending` reads it back)."""
    p = list(builder.pending)
    k = len(p)
    obs_dim = p[0].obs.shape[0] if p else 0
    act_dim = p[0].action.shape[0] if p else 0
    return {
        f"{prefix}.obs": torch.as_tensor(
            np.stack([r.obs for r in p]) if p else np.zeros((0, obs_dim)), dtype=torch.float32
        ),
        f"{prefix}.action": torch.as_tensor(
            np.stack([r.action for r in p]) if p else np.zeros((0, act_dim)), dtype=torch.float32
        ),
        f"{prefix}.next_obs": torch.as_tensor(
            np.stack([r.next_obs for r in p]) if p else np.zeros((0, obs_dim)), dtype=torch.float32
        ),
        f"{prefix}.reward": torch.tensor([r.reward for r in p], dtype=torch.float64).reshape(k),
        f"{prefix}.flags": torch.tensor(
            [[r.terminated, r.truncated, r.episode_id, r.step] for r in p], dtype=torch.int64
        ).reshape(k, 4),
    }


def load_pending(builder: NStepBuilder, state: dict[str, torch.Tensor], prefix: str) -> None:
    """Restore what `pending_state` wrote (KeyError when the checkpoint has no window)."""
    obs, action, next_obs = (state[f"{prefix}.{f}"].numpy() for f in ("obs", "action", "next_obs"))
    reward, flags = state[f"{prefix}.reward"].tolist(), state[f"{prefix}.flags"].tolist()
    builder.pending = deque(
        StepRecord(
            obs[i].astype(np.float32),
            action[i].astype(np.float32),
            float(reward[i]),
            next_obs[i].astype(np.float32),
            bool(f[0]),
            bool(f[1]),
            int(f[2]),
            int(f[3]),
        )
        for i, f in enumerate(flags)
    )
