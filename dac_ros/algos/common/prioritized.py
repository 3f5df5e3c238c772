"""Proportional prioritised replay (Schaul et al. 2016) with a protected demonstration region (DDPGfD).

Priorities live in a numpy sum tree (and a min tree, for the importance-weight normaliser). Leaf i holds
p_i^alpha, with p_i = |delta_i| + eps (+ eps_D for demonstrations); P(i) = p_i^alpha / sum_k p_k^alpha.
Indices [0, n_demo) hold D_E and are never overwritten; agent transitions use a ring over
[n_demo, n_demo + capacity). Transition storage is tensors on the learner's device, like ReplayBuffer.
Sampling is stratified (one draw per equal-mass segment) with uniforms from the learner's torch.Generator,
so the checkpointed generator fixes every batch. Priorities are updated on the host: one device-to-host
copy of |delta| per update (the cost of a numpy sum tree)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch


class SumTree:
    """Sums and minima over `capacity` leaves (rounded up to a power of two; empty leaves: sum 0, min inf)."""

    def __init__(self, capacity: int):
        self.capacity = int(capacity)
        self.depth = max(self.capacity - 1, 0).bit_length()
        self.leaf0 = 1 << self.depth  # index of leaf 0 in the node arrays
        self.sums = np.zeros(2 * self.leaf0, dtype=np.float64)
        self.mins = np.full(2 * self.leaf0, np.inf, dtype=np.float64)

    @property
    def leaves(self) -> np.ndarray:
        return self.sums[self.leaf0 : self.leaf0 + self.capacity]

    def total(self) -> float:
        return float(self.sums[1])

    def min(self) -> float:
        return float(self.mins[1])

    def update(self, idx: np.ndarray, values: np.ndarray) -> None:
        """Set leaves `idx` to `values` (a repeated index keeps its last value) and refresh their ancestors."""
        node = np.asarray(idx, dtype=np.int64) + self.leaf0
        values = np.asarray(values, dtype=np.float64)
        self.sums[node] = values
        self.mins[node] = values
        for _ in range(self.depth):  # every leaf has the same depth; repeated parents get the same value
            node = node // 2
            self.sums[node] = self.sums[2 * node] + self.sums[2 * node + 1]
            self.mins[node] = np.minimum(self.mins[2 * node], self.mins[2 * node + 1])

    def rebuild(self, leaves: np.ndarray) -> None:
        """Set every leaf at once (leaves beyond len(leaves) are empty) and recompute the whole tree."""
        self.sums[:] = 0.0
        self.mins[:] = np.inf
        n = len(leaves)
        self.sums[self.leaf0 : self.leaf0 + n] = leaves
        self.mins[self.leaf0 : self.leaf0 + n] = leaves
        width = self.leaf0
        while width > 1:
            half = width // 2
            lo = self.sums[width : 2 * width].reshape(half, 2)
            self.sums[half:width] = lo.sum(1)
            self.mins[half:width] = self.mins[width : 2 * width].reshape(half, 2).min(1)
            width = half

    def prefix_sum(self, n: int) -> float:
        """Sum of leaves [0, n)."""
        if n <= 0:
            return 0.0
        if n >= self.leaf0:
            return self.total()
        total, node = 0.0, n + self.leaf0  # walk up from leaf n, adding every left sibling
        while node > 1:
            if node & 1:
                total += self.sums[node - 1]
            node //= 2
        return float(total)

    def find(self, mass: np.ndarray) -> np.ndarray:
        """Leaf indices i with prefix_sum(i) <= mass < prefix_sum(i + 1), vectorised descent."""
        mass = np.asarray(mass, dtype=np.float64).copy()
        node = np.ones(mass.shape, dtype=np.int64)
        while node[0] < self.leaf0:
            left = self.sums[2 * node]
            go_right = mass >= left
            mass = np.where(go_right, mass - left, mass)
            node = 2 * node + go_right
        return node - self.leaf0


class PrioritizedBatch(NamedTuple):
    """A prioritised sample: the 1-step transition, its n-step return, and what PER needs."""

    obs: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    next_obs: torch.Tensor
    dones: torch.Tensor
    n_rewards: torch.Tensor
    """sum_{k<n'} gamma^k r_{t+k} over the n' <= n steps left in the episode."""
    n_next_obs: torch.Tensor
    """s_{t+n'}."""
    n_dones: torch.Tensor
    """1.0 when the episode terminated within the n' steps (no bootstrap)."""
    n_discounts: torch.Tensor
    """gamma^{n'}."""
    weights: torch.Tensor
    """Importance weights (N P(i))^-beta / max_j (N P(j))^-beta."""
    indices: torch.Tensor | None
    """Rows in the buffer (None: a plain batch, or the graph's input: no priorities to update)."""
    is_demo: torch.Tensor


class PrioritizedReplay:
    """Prioritised replay of `capacity` agent transitions beside `n_demo` permanent demonstrations."""

    FIELDS = ("obs", "actions", "rewards", "next_obs", "dones", "n_rewards", "n_next_obs", "n_dones", "n_discounts")

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        capacity: int,
        device: torch.device | str = "cpu",
        alpha: float = 0.6,
        eps: float = 1e-3,
        eps_demo: float = 0.1,
        n_demo: int = 0,
    ):
        if capacity < 1:
            raise ValueError(f"replay capacity must be >= 1, got {capacity}")
        self.obs_dim, self.act_dim, self.device = obs_dim, act_dim, torch.device(device)
        self.alpha, self.eps, self.eps_demo = alpha, eps, eps_demo
        self._allocate(int(capacity), int(n_demo))

    def _allocate(self, capacity: int, n_demo: int) -> None:
        self.capacity, self.n_demo = capacity, n_demo
        total = capacity + n_demo
        d = self.device
        # torch.empty, as replay.ReplayBuffer: rows are read only below n_demo + size, after they are written
        self.obs = torch.empty(total, self.obs_dim, device=d)
        self.actions = torch.empty(total, self.act_dim, device=d)
        self.rewards = torch.empty(total, device=d)
        self.next_obs = torch.empty(total, self.obs_dim, device=d)
        self.dones = torch.empty(total, device=d)
        self.n_rewards = torch.empty(total, device=d)
        self.n_next_obs = torch.empty(total, self.obs_dim, device=d)
        self.n_dones = torch.empty(total, device=d)
        self.n_discounts = torch.empty(total, device=d)
        self.tree = SumTree(total)
        self.pos = 0  # next agent slot, relative to n_demo
        self.size = 0  # agent transitions held
        self.max_priority = 1.0

    def __len__(self) -> int:
        return self.n_demo + self.size

    # ---- writing -------------------------------------------------------------------------------------
    def _write(self, i: int, row: tuple) -> None:
        for name, value in zip(self.FIELDS, row):
            getattr(self, name)[i] = torch.as_tensor(value, dtype=torch.float32)

    def add(self, obs, action, reward, next_obs, done, n_reward, n_next_obs, n_done, n_discount) -> int:
        """Store one agent transition with priority max_i p_i (Schaul et al.); returns its index. When the
        ring is full the oldest agent transition is overwritten, never a demonstration."""
        i = self.n_demo + self.pos
        self._write(
            i,
            (
                obs,
                action,
                float(reward),
                next_obs,
                float(done),
                float(n_reward),
                n_next_obs,
                float(n_done),
                float(n_discount),
            ),
        )
        self.tree.update(np.array([i]), np.array([self.max_priority**self.alpha]))
        self.pos = (self.pos + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        return i

    def set_demonstrations(self, rows: list[tuple]) -> None:
        """Make `rows` (the `add` fields) the permanent region [0, n_demo); only before agent data arrives."""
        if self.size:
            raise RuntimeError("demonstrations must be set before any agent transition is stored")
        self._allocate(self.capacity, len(rows))
        for i, row in enumerate(rows):
            self._write(i, row)
        p = self.max_priority + self.eps_demo
        self.tree.rebuild(np.full(len(rows), p**self.alpha))

    def priorities(self, td_abs: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """p_i = |delta_i| + eps, plus eps_D where i is a demonstration."""
        return np.abs(td_abs) + self.eps + self.eps_demo * (idx < self.n_demo)

    def update_priorities(self, idx, td_abs) -> None:
        """Set p_i from the TD errors of the sampled transitions."""
        idx = idx.detach().cpu().numpy() if torch.is_tensor(idx) else np.asarray(idx)
        td = td_abs.detach().cpu().numpy() if torch.is_tensor(td_abs) else np.asarray(td_abs)
        p = self.priorities(td.astype(np.float64), idx)
        self.tree.update(idx, p**self.alpha)
        self.max_priority = max(self.max_priority, float(p.max()))

    # ---- sampling ------------------------------------------------------------------------------------
    def sample_indices(self, batch_size: int, generator: torch.Generator, demo_only: bool = False) -> np.ndarray:
        """Stratified proportional sampling: one index per segment of equal priority mass."""
        if len(self) == 0 or (demo_only and self.n_demo == 0):
            raise RuntimeError("sampling from an empty prioritised replay")
        total = self.tree.prefix_sum(self.n_demo) if demo_only else self.tree.total()
        u = torch.rand(batch_size, generator=generator, device=generator.device).cpu().numpy().astype(np.float64)
        mass = (np.arange(batch_size) + u) * (total / batch_size)
        idx = self.tree.find(np.minimum(mass, np.nextafter(total, 0.0)))
        limit = self.n_demo if demo_only else self.n_demo + self.size
        return np.minimum(idx, limit - 1)

    def sample(
        self, batch_size: int, generator: torch.Generator, beta: float = 1.0, demo_only: bool = False
    ) -> PrioritizedBatch:
        idx = self.sample_indices(batch_size, generator, demo_only)
        if demo_only:
            leaves = self.tree.leaves[: self.n_demo]
            total, n, p_min = leaves.sum(), self.n_demo, leaves.min()
        else:
            total, n, p_min = self.tree.total(), len(self), self.tree.min()
        probs = self.tree.leaves[idx] / total
        weights = (n * probs) ** (-beta) / (n * p_min / total) ** (-beta)
        t = torch.as_tensor(idx, device=self.device)
        return PrioritizedBatch(
            **{f: getattr(self, f)[t] for f in self.FIELDS},
            weights=torch.as_tensor(weights, dtype=torch.float32, device=self.device),
            indices=t,
            is_demo=(t < self.n_demo).float(),
        )

    # ---- persistence ---------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, torch.Tensor]:
        n = len(self)
        state = {f"replay.{f}": getattr(self, f)[:n].cpu().contiguous() for f in self.FIELDS}
        state["replay.priorities"] = torch.from_numpy(self.tree.leaves[:n].copy())
        state["replay.meta"] = torch.tensor([self.pos, self.size, self.capacity, self.n_demo], dtype=torch.int64)
        state["replay.max_priority"] = torch.tensor([self.max_priority], dtype=torch.float64)
        return state

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        pos, size, capacity, n_demo = (int(v) for v in state["replay.meta"])
        if capacity != self.capacity:
            raise ValueError(f"checkpoint replay capacity {capacity} != configured {self.capacity}")
        if n_demo != self.n_demo:
            self._allocate(capacity, n_demo)
        n = n_demo + size
        for f in self.FIELDS:
            getattr(self, f)[:n] = state[f"replay.{f}"].to(self.device)
        self.tree.rebuild(state["replay.priorities"].numpy().astype(np.float64))
        self.pos, self.size = pos, size
        self.max_priority = float(state["replay.max_priority"][0])
