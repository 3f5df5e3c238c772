"""Replay storage: a uniform ring buffer of transitions, kept as preallocated tensors on the learner's
device, sampled with the learner's own torch.Generator (so a seed fixes every batch)."""

from __future__ import annotations

import torch

from dac_ros.algos.common.nstep import NStep, NStepBuilder, load_pending, pending_state, record_of
from dac_ros.types import Batch, Demonstrations, Transition


class ReplayBuffer:
    """Uniform replay D (Algorithm 1 line 4)."""

    FIELDS = ("obs", "actions", "rewards", "next_obs", "dones")

    def __init__(self, obs_dim: int, act_dim: int, capacity: int, device: torch.device | str = "cpu"):
        self.capacity, self.device = int(capacity), torch.device(device)
        self.obs_dim, self.act_dim = obs_dim, act_dim
        # torch.empty, not zeros: rows are only read below `size`, after they are written, and an untouched
        # page costs no memory (a 1M-row Humanoid-v5 replay held 2.8 GB from its first step with zeros;
        # benchmarks/speed/bench_replay_memory.py)
        self.obs = torch.empty(self.capacity, obs_dim, device=self.device)
        self.actions = torch.empty(self.capacity, act_dim, device=self.device)
        self.rewards = torch.empty(self.capacity, device=self.device)
        self.next_obs = torch.empty(self.capacity, obs_dim, device=self.device)
        self.dones = torch.empty(self.capacity, device=self.device)
        self.pos = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(self, obs, action, reward: float, next_obs, done: bool) -> int:
        """Store one transition; returns its index."""
        if self.capacity < 1:
            raise ValueError("replay_size is 0: this algorithm keeps no replay buffer (set replay_size >= 1)")
        i = self.pos
        self.obs[i] = torch.as_tensor(obs, dtype=torch.float32)
        self.actions[i] = torch.as_tensor(action, dtype=torch.float32)
        self.rewards[i] = float(reward)
        self.next_obs[i] = torch.as_tensor(next_obs, dtype=torch.float32)
        self.dones[i] = float(done)
        self.pos = (self.pos + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        return i

    def add_transition(self, t: Transition) -> int:
        # Truncation by the time limit is not terminal: the target still bootstraps from next_obs.
        return self.add(t.obs, t.action, t.reward, t.next_obs, t.terminated)

    def extend(self, demos: Demonstrations) -> None:
        for k in range(len(demos)):
            self.add(demos.obs[k], demos.actions[k], demos.rewards[k], demos.next_obs[k], bool(demos.dones[k]))

    def sample_indices(self, batch_size: int, generator: torch.Generator) -> torch.Tensor:
        if self.size == 0:
            raise RuntimeError("sampling from an empty replay buffer")
        return torch.randint(0, self.size, (batch_size,), generator=generator, device=self.device)

    def batch(self, idx: torch.Tensor) -> Batch:
        return Batch(self.obs[idx], self.actions[idx], self.rewards[idx], self.next_obs[idx], self.dones[idx])

    def sample(self, batch_size: int, generator: torch.Generator) -> Batch:
        return self.batch(self.sample_indices(batch_size, generator))

    def state_dict(self) -> dict[str, torch.Tensor]:
        n = self.size
        state = {f"replay.{f}": getattr(self, f)[:n].cpu().contiguous() for f in self.FIELDS}
        state["replay.meta"] = torch.tensor([self.pos, self.size, self.capacity], dtype=torch.int64)
        return state

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        pos, size, capacity = (int(v) for v in state["replay.meta"])
        if capacity != self.capacity:
            raise ValueError(f"checkpoint replay capacity {capacity} != configured {self.capacity}")
        for f in self.FIELDS:
            getattr(self, f)[:size] = state[f"replay.{f}"].to(self.device)
        self.pos, self.size = pos, size


class ScoredReplay(ReplayBuffer):
    """ReplayBuffer with one float per row that the learner computes once from the row's state and reads back at
    sampling time: DAC's support indicator of Eq. 15, which depends on s alone through the RND estimate fixed
    after Eq. 14's fit. A row is unscored (NaN) from its `add` until the learner scores it (`pending`, in the
    order added); the column is saved with the replay, so a resumed run reads the same values.

    `n_step` > 1 (config.DACConfig.n_step): every row also keeps its n-step return (`nstep.NStep`), and
    `add_transition` passes the stream through an NStepBuilder, so a row enters once its window is complete; the
    builder's open window is saved with the replay. `n_step` = 1 stores exactly what ReplayBuffer stores."""

    N_FIELDS = ("n_rewards", "n_next_obs", "n_dones", "n_discounts")

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        capacity: int,
        device: torch.device | str = "cpu",
        n_step: int = 1,
        gamma: float = 0.99,
    ):
        super().__init__(obs_dim, act_dim, capacity, device)
        self.score = torch.full((self.capacity,), float("nan"), device=self.device)
        self.pending: list[int] = []
        self.n_step, self.gamma = int(n_step), float(gamma)
        self.builder = NStepBuilder(self.n_step, self.gamma) if self.n_step > 1 else None
        if self.builder is not None:
            self.n_rewards = torch.empty(self.capacity, device=self.device)
            self.n_next_obs = torch.empty(self.capacity, obs_dim, device=self.device)
            self.n_dones = torch.empty(self.capacity, device=self.device)
            self.n_discounts = torch.empty(self.capacity, device=self.device)

    def add(
        self,
        obs,
        action,
        reward: float,
        next_obs,
        done: bool,
        n_reward: float | None = None,
        n_next_obs=None,
        n_done: bool | None = None,
        n_discount: float | None = None,
    ) -> int:
        """Store one row; with n-step columns, the n-step part defaults to the 1-step transition itself."""
        i = super().add(obs, action, reward, next_obs, done)
        self.score[i] = float("nan")
        self.pending.append(i)
        if self.builder is not None:
            self.n_rewards[i] = float(reward if n_reward is None else n_reward)
            self.n_next_obs[i] = torch.as_tensor(next_obs if n_next_obs is None else n_next_obs, dtype=torch.float32)
            self.n_dones[i] = float(done if n_done is None else n_done)
            self.n_discounts[i] = self.gamma if n_discount is None else float(n_discount)
        return i

    def add_transition(self, t: Transition) -> int:
        if self.builder is None:
            return super().add_transition(t)
        for row in self.builder.push(record_of(t)):
            self.add(*row)
        return (self.pos - 1) % self.capacity

    def nstep(self, idx: torch.Tensor) -> NStep | None:
        """The n-step part of rows `idx` (None for n_step = 1)."""
        if self.builder is None:
            return None
        return NStep(self.n_rewards[idx], self.n_next_obs[idx], self.n_dones[idx], self.n_discounts[idx])

    def unscore_all(self) -> None:
        """Every stored row unscored again (the scoring function changed: a new fit of Eq. 14)."""
        self.score.fill_(float("nan"))
        self.pending = list(range(self.size))

    def state_dict(self) -> dict[str, torch.Tensor]:
        state = super().state_dict()
        state["replay.score"] = self.score[: self.size].cpu().contiguous()
        if self.builder is not None:
            for f in self.N_FIELDS:
                state[f"replay.{f}"] = getattr(self, f)[: self.size].cpu().contiguous()
            state.update(pending_state(self.builder, "replay.nstep_pending"))
        return state

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        super().load_state_dict(state)
        self.score.fill_(float("nan"))
        if "replay.score" in state:  # absent from checkpoints written before the column: every row rescored
            self.score[: self.size] = state["replay.score"].to(self.device)
        self.pending = torch.nonzero(torch.isnan(self.score[: self.size])).reshape(-1).tolist()
        if self.builder is not None:
            missing = [f for f in self.N_FIELDS if f"replay.{f}" not in state]
            if missing:
                raise ValueError(f"checkpoint replay has no n-step columns {missing}: written with n_step = 1")
            for f in self.N_FIELDS:
                getattr(self, f)[: self.size] = state[f"replay.{f}"].to(self.device)
            load_pending(self.builder, state, "replay.nstep_pending")


def demo_tensors(demos: Demonstrations, device: torch.device | str) -> Batch:
    """All demonstration pairs as one Batch on `device` (D_E is small: 25 trajectories)."""
    as_t = lambda a: torch.as_tensor(a, dtype=torch.float32, device=device)  # noqa: E731
    return Batch(as_t(demos.obs), as_t(demos.actions), as_t(demos.rewards), as_t(demos.next_obs), as_t(demos.dones))
