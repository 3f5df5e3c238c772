"""The acting side of a policy: holds a copy of the policy network, loads versioned weights, and picks
actions (uniform random during warm-up, sampled while training, the mean for evaluation).

The in-process trainer and the actor node use this same class with the same seed, so they draw the same
random numbers in the same order (lockstep equivalence)."""

from __future__ import annotations

import json
import time

import numpy as np
import torch

from dac_ros.algos.common.networks import DeterministicPolicy, EvalAveragedPolicy, TanhGaussianPolicy
from dac_ros.envs import EnvSpec
from dac_ros.numerics import flush_denormals
from dac_ros.weights import PolicyWeights, WeightsError, unpack_into

POLICY_KINDS = {"TanhGaussianPolicy": TanhGaussianPolicy, "DeterministicPolicy": DeterministicPolicy}
VERSION_WINDOW = 1_000_000
"""Largest plausible step of the policy version within one learner incarnation (a version further ahead is
refused: accepted, it would freeze the policy until the learner caught up)."""
INCARNATION_AHEAD_MS = 3_600_000
"""A learner incarnation (its start time in ms) more than this ahead of the actor's clock is refused."""


def build_policy(cls, arch: dict, obs_dim: int, act_dim: int, action_low, action_high, where: str) -> torch.nn.Module:
    """The policy network `arch` describes: its kind, hidden layers and, for a TanhGaussianPolicy, whether it
    carries a running observation normaliser (`"obs_norm": true`, the on-policy baselines; its statistics
    arrive with the weights) and whether evaluation acts with an average of it (`"eval_average": true`: a
    networks.EvalAveragedPolicy). WeightsError naming `where` for anything else."""
    obs_norm = arch.get("obs_norm", False)
    if not isinstance(obs_norm, bool) or (obs_norm and cls is not TanhGaussianPolicy):
        raise WeightsError(f"{where}: obs_norm {obs_norm!r} is not valid for a {arch['kind']}")
    average = arch.get("eval_average", False)
    if not isinstance(average, bool) or (average and cls is not TanhGaussianPolicy):
        raise WeightsError(f"{where}: eval_average {average!r} is not valid for a {arch['kind']}")
    try:
        hidden = tuple(int(h) for h in arch["hidden"])
    except (KeyError, TypeError, ValueError) as e:
        raise WeightsError(f"{where}: layout names no hidden layers ({e!r})") from None
    kwargs = {"obs_norm": True} if obs_norm else {}
    policy = cls(obs_dim, act_dim, hidden, action_low, action_high, **kwargs)
    if average:  # evaluation acts with the learner's Polyak average of the policy (config.DACConfig.eval_policy_tau)
        return EvalAveragedPolicy(policy, cls(obs_dim, act_dim, hidden, action_low, action_high, **kwargs))
    return policy


class PolicyActor:
    def __init__(
        self,
        spec: EnvSpec,
        seed: int = 0,
        exploration_noise: float = 0.1,
        arch: dict | None = None,
        run_id: str | None = None,
    ):
        """`arch`: the policy architecture to accept; None locks onto the first weights received. `run_id`:
        accept weights of this run only (None: any)."""
        flush_denormals()  # the learner's floating-point mode (dac_ros/numerics.py): lockstep equivalence
        self.spec, self.task, self.obs_dim, self.act_dim = spec, spec.task, spec.obs_dim, spec.act_dim
        self.action_low, self.action_high = spec.action_low, spec.action_high
        self.rng = np.random.default_rng(seed + 1_000_003)  # warm-up actions
        self.generator = torch.Generator().manual_seed(seed + 2_000_003)  # policy sampling
        self.exploration_noise = exploration_noise
        self.policy: torch.nn.Module | None = None
        self.arch: dict | None = arch
        self.version = 0
        self.incarnation = 0
        """The learner incarnation the held weights come from (docs/ros.md, "Faults and restarts")."""
        self.run_id = run_id

    def load_weights(self, w: PolicyWeights) -> None:
        """Load `w`; raises WeightsError (naming what differs) and keeps the current policy otherwise."""
        where = f"policy weights v{w.version} from {w.algorithm or '?'}"
        if w.task != self.task:
            raise WeightsError(f"{where}: for task {w.task!r}, this actor runs {self.task!r}")
        if w.obs_dim != self.obs_dim or w.act_dim != self.act_dim:
            raise WeightsError(f"{where}: dims {w.obs_dim}/{w.act_dim}, this task has {self.obs_dim}/{self.act_dim}")
        if self.run_id is not None and w.run_id != self.run_id:
            raise WeightsError(f"{where}: of run {w.run_id!r}, this actor serves run {self.run_id!r}", "peer")
        if w.incarnation != self.incarnation:
            if w.incarnation < self.incarnation:
                raise WeightsError(
                    f"{where}: from learner incarnation {w.incarnation}, older than the held {self.incarnation}",
                    "duplicate",
                )
            if w.incarnation > time.time() * 1000 + INCARNATION_AHEAD_MS:
                raise WeightsError(f"{where}: learner incarnation {w.incarnation} lies in the future", "peer")
            # a restarted learner: its versions continue from its checkpoint, below the held one
        elif w.version <= self.version:
            raise WeightsError(f"{where}: not newer than the held version {self.version}", "duplicate")
        elif self.version > 0 and w.version - self.version > VERSION_WINDOW:
            raise WeightsError(
                f"{where}: {w.version - self.version} versions ahead of the held v{self.version} "
                f"(at most {VERSION_WINDOW})",
                "peer",
            )
        try:
            arch = json.loads(w.layout)["arch"]
            cls = POLICY_KINDS[arch["kind"]]
        except (json.JSONDecodeError, KeyError, TypeError) as e:
            raise WeightsError(f"{where}: layout names no known policy architecture ({e!r})") from None
        if self.arch is not None and arch != self.arch:
            raise WeightsError(f"{where}: architecture {arch} differs from this actor's {self.arch}")
        if self.policy is None:
            policy = build_policy(cls, arch, self.obs_dim, self.act_dim, self.action_low, self.action_high, where)
            unpack_into(policy, arch, w.layout, w.data, where)
        else:
            policy = self.policy
            unpack_into(policy, arch, w.layout, w.data, where)  # leaves policy unchanged on error
        self.policy, self.arch, self.version, self.incarnation = policy, arch, w.version, w.incarnation

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False, warmup: bool = False) -> np.ndarray:
        if warmup or self.policy is None:
            if deterministic and self.policy is None:
                return ((self.action_low + self.action_high) / 2).astype(np.float32)
            return self.rng.uniform(self.action_low, self.action_high).astype(np.float32)
        o = torch.as_tensor(np.asarray(obs, dtype=np.float32)).unsqueeze(0)
        action, _ = self.policy(o, deterministic=deterministic, generator=self.generator)
        action = action.squeeze(0).numpy()
        if isinstance(self.policy, DeterministicPolicy) and not deterministic:
            # DDPG-style exploration: Gaussian noise scaled to the action range.
            scale = (self.action_high - self.action_low) / 2
            action = action + self.exploration_noise * scale * self.rng.standard_normal(self.act_dim)
            action = np.clip(action, self.action_low, self.action_high)
        return action.astype(np.float32)
