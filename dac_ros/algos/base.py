"""The one algorithm contract: the training core, the nodes, the evaluation protocol and the
benchmarks treat DAC and every baseline alike through it."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from dac_ros.checkpoint import optimizer_from_flat, optimizer_to_flat
from dac_ros.compiled import UpdateRunner, check_precision
from dac_ros.config import AlgoConfig
from dac_ros.envs import EnvSpec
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

    def __init__(self, spec: EnvSpec, cfg: AlgoConfig, seed: int = 0):
        self.spec, self.cfg, self.seed = spec, cfg, seed
        self.obs_dim, self.act_dim = spec.obs_dim, spec.act_dim
        self.action_low, self.action_high = spec.action_low, spec.action_high
        self.device = resolve_device(cfg.device)
        check_precision(cfg.precision, self.device)
        if cfg.compile or cfg.precision != "fp32":  # dac_ros/compiled.py: wraps the subclass's update()
            self.update = UpdateRunner(self, self.update)
        torch.manual_seed(seed)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(seed)
        self.replay = self.make_replay()
        self.demos: Batch | None = None
        """D_E as tensors, for the algorithms that sample it (part of the state)."""
        self.updates = 0
        self.policy: nn.Module

    def make_replay(self):
        """The transition store of this algorithm (uniform replay D of cfg.replay_size by default; the
        on-policy algorithms keep one rollout, DDPGfD a prioritised buffer)."""
        return ReplayBuffer(self.obs_dim, self.act_dim, self.cfg.replay_size, self.device)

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

    def extra_tensors(self) -> dict[str, torch.Tensor]:
        """Free-standing tensors (e.g. SAC's log temperature) that are state."""
        return {}

    def state_dict(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """The whole algorithm state as (tensors, JSON-able meta): networks, optimisers, free tensors, the
        replay, D_E and the sampling generator. Subclasses with plain-value state extend `meta["algo_state"]`."""
        tensors: dict[str, torch.Tensor] = {}
        meta: dict[str, Any] = {"optimizers": {}}
        for name, m in self.modules().items():
            for k, v in m.state_dict().items():
                tensors[f"module.{name}.{k}"] = v.detach().cpu().contiguous()
        for name, opt in self.optimizers().items():
            t, m = optimizer_to_flat(f"optim.{name}", opt)
            tensors.update(t)
            meta["optimizers"][name] = m
        for name, v in self.extra_tensors().items():
            tensors[f"extra.{name}"] = v.detach().cpu().reshape(-1).clone()
        tensors.update(self.replay.state_dict())
        if self.demos is not None:
            for f, v in self.demos._asdict().items():
                tensors[f"demos.{f}"] = v.cpu().contiguous()
        tensors["rng.algo"] = self.generator.get_state()
        return tensors, meta

    def load_state_dict(self, tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> None:
        """Restore what `state_dict` wrote; KeyError/RuntimeError/ValueError when it does not fit."""
        for name, m in self.modules().items():
            head = f"module.{name}."
            m.load_state_dict({k[len(head):]: v for k, v in tensors.items() if k.startswith(head)})
        for name, opt in self.optimizers().items():
            optimizer_from_flat(f"optim.{name}", opt, tensors, meta["optimizers"][name])
        for name, v in self.extra_tensors().items():
            if f"extra.{name}" not in tensors and name in self.optional_extra:
                continue  # state added after the checkpoint was written: keep its initial value
            with torch.no_grad():
                v.copy_(tensors[f"extra.{name}"].reshape(v.shape))
        self.replay.load_state_dict(tensors)
        if "demos.obs" in tensors:
            self.demos = Batch(*(tensors[f"demos.{f}"].to(self.device) for f in Batch._fields))
        self.generator.set_state(tensors["rng.algo"])

    def check_demonstrations(self, demos: Demonstrations, label: str, unit: str = "transition") -> None:
        """ValueError naming what is wrong with a demonstration set for this task: empty, or other dims."""
        if len(demos) == 0:
            raise ValueError(f"{label} needs at least one demonstration {unit}")
        if demos.obs.shape[1] != self.obs_dim or demos.actions.shape[1] != self.act_dim:
            raise ValueError(f"demonstrations have obs/action dims {demos.obs.shape[1]}/{demos.actions.shape[1]}, "
                             f"the task has {self.obs_dim}/{self.act_dim}")
