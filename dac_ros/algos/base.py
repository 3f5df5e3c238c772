"""The one algorithm contract: the training core, the nodes, the evaluation protocol and the
benchmarks treat DAC and every baseline alike through it."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from dac_ros.config import AlgoConfig
from dac_ros.replay import ReplayBuffer
from dac_ros.types import Batch, Demonstrations, Transition
from dac_ros.weights import pack_module

Stats = dict[str, torch.Tensor]
"""Scalar tensors per update; converted to floats only when logged (no sync per update)."""


def resolve_device(device: str) -> torch.device:
    """'auto' picks CUDA when present, else the CPU."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def make_adam(params, lr: float) -> torch.optim.Adam:
    params = list(params)
    try:  # the fused kernel is several times faster for many small tensors, CPU and CUDA alike
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.Adam(params, lr=lr)


def discriminator_step(discriminator: nn.Module, optimizer: torch.optim.Optimizer, policy_obs: torch.Tensor,
                       policy_actions: torch.Tensor, expert_obs: torch.Tensor, expert_actions: torch.Tensor) -> Stats:
    """One Adam step on the discriminator BCE (Theorem 2): policy pairs label 1, expert pairs label 0.
    Shared by DAC (same states, different actions) and the occupancy discriminators of GAIL and POfD."""
    from dac_ros.networks import discriminator_loss

    logit_policy = discriminator(policy_obs, policy_actions)
    logit_expert = discriminator(expert_obs, expert_actions)
    loss = discriminator_loss(logit_policy, logit_expert)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    accuracy = 0.5 * ((logit_policy > 0).float().mean() + (logit_expert < 0).float().mean())
    return {"loss/discriminator": loss.detach(), "discriminator/accuracy": accuracy.detach()}


class Algorithm:
    """Base of every algorithm. Subclasses define the networks in __init__ and `update`."""

    name: ClassVar[str] = ""
    config_cls: ClassVar[type[AlgoConfig]] = AlgoConfig
    uses_demonstrations: ClassVar[bool] = False
    """True when the algorithm needs D_E before training (set_demonstrations)."""

    def __init__(self, obs_dim: int, act_dim: int, action_low, action_high, cfg: AlgoConfig, seed: int = 0):
        self.obs_dim, self.act_dim, self.cfg, self.seed = obs_dim, act_dim, cfg, seed
        self.action_low = np.asarray(action_low, dtype=np.float32)
        self.action_high = np.asarray(action_high, dtype=np.float32)
        self.device = resolve_device(cfg.device)
        torch.manual_seed(seed)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(seed)
        self.replay = ReplayBuffer(obs_dim, act_dim, cfg.replay_size, self.device)
        self.updates = 0
        self.policy: nn.Module

    # ---- data ---------------------------------------------------------------------------------
    def set_demonstrations(self, demos: Demonstrations) -> dict[str, float]:
        """Give the algorithm D_E (called once before training); returns summary statistics."""
        return {}

    def observe(self, transition: Transition) -> None:
        """Store one environment transition."""
        self.replay.add_transition(transition)

    def updates_due(self, env_steps: int) -> int:
        """Updates to run after the `env_steps`-th transition (K per step after warm-up)."""
        if env_steps < self.cfg.warmup_steps or len(self.replay) < self.cfg.batch_size:
            return 0
        return self.cfg.updates_per_step

    def sample(self) -> Batch:
        return self.replay.sample(self.cfg.batch_size, self.generator)

    # ---- learning -----------------------------------------------------------------------------
    def update(self, batch: Batch | None = None) -> Stats:
        """One gradient update on `batch` (sampled from replay when None)."""
        raise NotImplementedError

    # ---- acting -------------------------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        o = torch.as_tensor(obs, dtype=torch.float32, device=self.device).unsqueeze(0)
        action, _ = self.policy(o, deterministic=deterministic, generator=self.generator)
        return action.squeeze(0).cpu().numpy()

    def policy_arch(self) -> dict[str, Any]:
        """What an actor needs to rebuild the policy network (checked when weights arrive)."""
        return {"kind": type(self.policy).__name__, "obs_dim": self.obs_dim, "act_dim": self.act_dim,
                "hidden": list(self.cfg.hidden)}

    def policy_state(self) -> tuple[str, np.ndarray]:
        """(layout JSON, float32 data) of the policy network only."""
        return pack_module(self.policy, self.policy_arch())

    # ---- persistence --------------------------------------------------------------------------
    def modules(self) -> dict[str, nn.Module]:
        """Every network whose parameters are part of the algorithm's state."""
        return {k: v for k, v in vars(self).items() if isinstance(v, nn.Module)}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {k: v for k, v in vars(self).items() if isinstance(v, torch.optim.Optimizer)}

    optional_extra: frozenset[str] = frozenset()
    """Names in extra_tensors() that a checkpoint from an earlier version may lack (they keep their
    initial value on load); every other name is required."""

    def check_demonstrations(self, demos: Demonstrations, label: str, unit: str = "transition") -> None:
        """ValueError naming what is wrong with a demonstration set for this task: empty, or other dims."""
        if len(demos) == 0:
            raise ValueError(f"{label} needs at least one demonstration {unit}")
        if demos.obs.shape[1] != self.obs_dim or demos.actions.shape[1] != self.act_dim:
            raise ValueError(f"demonstrations have obs/action dims {demos.obs.shape[1]}/{demos.actions.shape[1]}, "
                             f"the task has {self.obs_dim}/{self.act_dim}")

    def extra_tensors(self) -> dict[str, torch.Tensor]:
        """Free-standing tensors (e.g. SAC's log temperature) that are state."""
        return {}
