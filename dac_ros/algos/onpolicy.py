"""Shared on-policy machinery of GAIL, POfD and POfD+BC (docs/baselines.md).

`OnPolicyAlgorithm` turns the algorithm contract into on-policy iterations: `observe()` appends a transition
to the rollout (kept in `self.replay`, a ReplayBuffer of `rollout_steps` rows), `updates_due()` returns 1
once the rollout is full, and `update()` runs one iteration and clears it; the core then emits the new
weights and the actor samples the next rollout with them. The policy does not change during a rollout,
so log pi_old(a|s) is recomputed at update time from the stored (s, a).

One iteration, in the order of Ho & Ermon (2016) Alg. 1 and Kang et al. (2018) Alg. 1:
  0. (cfg.obs_norm) the rollout's states enter the running observation statistics of pi and V
     (`networks.RunningObsNorm`, part of the policy module, so they reach the actors with its weights); the
     whole iteration, pi_old included, uses the updated statistics (as OpenAI Baselines' TRPO does);
  1. `pre_policy_step`: the occupancy discriminator step (AdversarialOnPolicy) on the fresh rollout;
  2. `learner_rewards`: the reward the policy maximises (GAIL: -log D; POfD: r - lambda1 log D);
  3. GAE(lambda) advantages and value targets from V_phi (Schulman et al. 2016);
  4. the policy step on L(theta) = E[pi/pi_old A] + c_H H(pi) - aux (aux: POfD+BC's BC term), either
     TRPO (max L s.t. mean KL(pi_old || pi) <= delta: natural gradient by conjugate gradient, backtracking
     line search) or PPO (clipped surrogate, epochs of minibatches);
  5. value regression on the GAE returns.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import torch
from torch import nn
from torch.nn import functional as F

from dac_ros.algos.base import Algorithm, Stats, discriminator_step, make_adam
from dac_ros.algos.common.networks import Discriminator, TanhGaussianPolicy, VNetwork
from dac_ros.algos.common.replay import ReplayBuffer, demo_tensors
from dac_ros.algos.trpo import gaussian_kl, surrogate_objective, trpo_step
from dac_ros.config import OnPolicyConfig
from dac_ros.envs import EnvSpec
from dac_ros.types import Demonstrations, Transition


class Rollout(NamedTuple):
    """One iteration's transitions, in the order they were collected."""

    obs: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    """The delayed environment reward (the only one a learner may use)."""
    next_obs: torch.Tensor
    dones: torch.Tensor
    """1.0 where next_obs is terminal (no bootstrap)."""
    continues: torch.Tensor
    """1.0 where row t+1 is the next step of row t's episode (GAE chains only across these)."""


# ---- GAE ---------------------------------------------------------------------------------------------
def compute_gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    next_values: torch.Tensor,
    dones: torch.Tensor,
    continues: torch.Tensor,
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """GAE(lambda): delta_t = r_t + gamma (1 - d_t) V(s'_t) - V(s_t), A_t = delta_t + gamma lambda c_t A_{t+1}.

    V(s'_t) is bootstrapped at truncations and at the end of the rollout; c_t = 0 cuts the chain at episode
    boundaries. Returns (advantages, value targets A + V)."""
    deltas = rewards + gamma * (1.0 - dones) * next_values - values
    advantages = torch.zeros_like(rewards)
    last = torch.zeros((), dtype=rewards.dtype, device=rewards.device)
    for t in range(rewards.shape[0] - 1, -1, -1):
        last = deltas[t] + gamma * lam * continues[t] * last
        advantages[t] = last
    return advantages, advantages + values


# ---- policy objectives -------------------------------------------------------------------------------
def ppo_policy_loss(
    logp: torch.Tensor, logp_old: torch.Tensor, advantages: torch.Tensor, clip_coef: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """PPO's clipped surrogate (Schulman et al. 2017, Eq. 7) as a loss: E[max(-A r, -A clip(r, 1-e, 1+e))]."""
    ratio = (logp - logp_old).exp()
    pg_loss1 = -advantages * ratio
    pg_loss2 = -advantages * ratio.clamp(1.0 - clip_coef, 1.0 + clip_coef)
    return torch.max(pg_loss1, pg_loss2).mean(), ratio


def gaussian_entropy(log_std: torch.Tensor) -> torch.Tensor:
    """Mean entropy of the pre-tanh Gaussian, sum_i (log sigma_i + 0.5 log(2 pi e))."""
    return (log_std + 0.5 * (1.0 + math.log(2 * math.pi))).sum(-1).mean()


# ---- the on-policy algorithm -------------------------------------------------------------------------
class OnPolicyAlgorithm(Algorithm):
    """Rollout + GAE + TRPO/PPO. Subclasses set the reward (`learner_rewards`), an optional step before the
    policy step (`pre_policy_step`) and an optional auxiliary policy loss (`aux_batch`/`aux_loss`)."""

    config_cls = OnPolicyConfig
    optional_extra = frozenset({"value_stats", "trpo_rejected"})  # checkpoints written before these existed
    cfg: OnPolicyConfig
    replay: ReplayBuffer  # one seed per process: never None
    policy: TanhGaussianPolicy

    def __init__(self, spec: EnvSpec, cfg: OnPolicyConfig, seed: int = 0):
        if cfg.policy_optimizer not in ("trpo", "ppo"):
            raise ValueError(f"policy_optimizer must be 'trpo' or 'ppo', got {cfg.policy_optimizer!r}")
        if cfg.rollout_steps < 2:
            raise ValueError(f"rollout_steps must be >= 2, got {cfg.rollout_steps}")
        super().__init__(spec, cfg, seed)
        obs_dim, act_dim, action_low, action_high = spec.dims()
        h = tuple(cfg.hidden)
        self.policy = TanhGaussianPolicy(obs_dim, act_dim, h, action_low, action_high, obs_norm=cfg.obs_norm).to(
            self.device
        )
        self.vf = VNetwork(obs_dim, h, obs_norm=cfg.obs_norm).to(self.device)
        self.v_optimizer = make_adam(self.vf.parameters(), cfg.lr)
        if cfg.policy_optimizer == "ppo":
            self.policy_optimizer = make_adam(self.policy.parameters(), cfg.lr)
        # The rollout (self.replay, sized to one iteration: make_replay) has per-row bookkeeping beside it.
        self.rollout_info = torch.zeros(cfg.rollout_steps, 4, dtype=torch.int64, device=self.device)
        """Per row: episode_id, step, truncated, policy_version."""
        self.rollout_version = 0
        self.dropped = 0
        self.value_stats = torch.tensor([0.0, 0.0, 0.0], dtype=torch.float64, device=self.device)
        """Running count, mean and sum of squared deviations of the value targets (cfg.value_norm)."""
        self.trpo_rejected = torch.zeros((), device=self.device)
        """TRPO updates whose natural step was not finite (parameters kept; `trpo_step`)."""

    def make_replay(self) -> ReplayBuffer:
        """The replay buffer of the contract, sized to one iteration's rollout."""
        return ReplayBuffer(self.obs_dim, self.act_dim, self.cfg.rollout_steps, self.device)

    # ---- data ---------------------------------------------------------------------------------------
    def observe(self, transition: Transition) -> None:
        """Append to the rollout. Only transitions of the policy that is acting now count: version 0
        (warm-up / no weights yet: uniform actions, not from pi) and versions older than the rollout's are
        dropped, and a newer version discards the rollout collected so far (an asynchronous actor's lag)."""
        version = int(transition.policy_version)
        if version <= 0 or (len(self.replay) and version < self.rollout_version):
            self.dropped += 1
            return
        if len(self.replay) and version > self.rollout_version:
            self.dropped += len(self.replay)
            self.clear_rollout()
        if len(self.replay) >= self.cfg.rollout_steps:  # full but not consumed (update not run): keep the newest
            self.dropped += len(self.replay)
            self.clear_rollout()
        self.rollout_version = version
        i = self.replay.add_transition(transition)
        self.rollout_info[i] = torch.tensor(
            [transition.episode_id, transition.step, int(transition.truncated), version], dtype=torch.int64
        )

    def updates_due(self, env_steps: int) -> int:
        """One iteration when the rollout holds `rollout_steps` transitions of the current policy."""
        return 1 if len(self.replay) >= self.cfg.rollout_steps else 0

    def clear_rollout(self) -> None:
        self.replay.pos = self.replay.size = 0

    def track_observations(self, obs: torch.Tensor) -> None:
        """Merge a rollout's states into the running observation statistics of pi and V (cfg.obs_norm; two
        copies of the same statistics, one in each network)."""
        for net in (self.policy, self.vf):
            if net.obs_norm is not None:
                net.obs_norm.update(obs)

    def policy_arch(self) -> dict[str, Any]:
        """The base architecture, plus `"obs_norm": true` when the policy carries the observation normaliser
        (the actor then builds one; its statistics come with the weights)."""
        arch = super().policy_arch()
        if self.policy.obs_norm is not None:
            arch["obs_norm"] = True
        return arch

    def rollout(self) -> Rollout:
        n = len(self.replay)
        info = self.rollout_info[:n]
        same_episode = (info[1:, 0] == info[:-1, 0]) & (info[1:, 1] == info[:-1, 1] + 1)
        dones = self.replay.dones[:n]
        ended = (dones[:-1] > 0) | (info[:-1, 2] > 0)
        continues = torch.zeros(n, device=self.device)
        continues[:-1] = (same_episode & ~ended).float()
        return Rollout(
            self.replay.obs[:n],
            self.replay.actions[:n],
            self.replay.rewards[:n],
            self.replay.next_obs[:n],
            dones,
            continues,
        )

    # ---- hooks ----------------------------------------------------------------------------------------
    def pre_policy_step(self, data: Rollout) -> Stats:
        return {}

    def learner_rewards(self, data: Rollout) -> torch.Tensor:
        """The reward the policy maximises (plain RL: the delayed environment reward)."""
        return data.rewards

    def aux_batch(self, size: int | None) -> Any:
        """Data of the auxiliary policy loss for a policy minibatch of `size` (None: TRPO's one batch per
        iteration); None: no auxiliary loss."""
        return None

    def aux_loss(self, aux: Any) -> torch.Tensor:
        raise NotImplementedError

    # ---- value standardisation (cfg.value_norm) ----------------------------------------------------------
    def value_mean_std(self) -> tuple[float, float]:
        count, mean, m2 = self.value_stats.tolist()
        if not self.cfg.value_norm or count < 2:
            return 0.0, 1.0
        return mean, max((m2 / count) ** 0.5, 1e-4)

    def values_of(self, obs: torch.Tensor, mean_std: tuple[float, float] | None = None) -> torch.Tensor:
        """V(s) in return units: the network's standardised output mapped back (with `mean_std`, or the
        current statistics)."""
        mean, std = mean_std if mean_std is not None else self.value_mean_std()
        return self.vf(obs) * std + mean

    def track_value_targets(self, targets: torch.Tensor) -> None:
        """Chan et al.'s parallel update of the running mean/variance with one rollout's targets."""
        t = targets.detach().double()
        n_b, mean_b = float(t.numel()), t.mean()
        m2_b = ((t - mean_b) ** 2).sum()
        n, mean, m2 = self.value_stats[0], self.value_stats[1], self.value_stats[2]
        total = n + n_b
        delta = mean_b - mean
        self.value_stats.copy_(torch.stack([total, mean + delta * n_b / total, m2 + m2_b + delta**2 * n * n_b / total]))

    # ---- one iteration ---------------------------------------------------------------------------------
    def update(self, batch: Rollout | None = None) -> Stats:  # type: ignore[override]  # a rollout, not a Batch
        cfg = self.cfg
        data = batch if batch is not None else self.rollout()
        n = data.obs.shape[0]

        # 0. The running observation statistics (identity when cfg.obs_norm is off).
        self.track_observations(data.obs)

        # 1. Discriminator (GAIL / POfD), then 2. the learner's reward with the updated discriminator.
        stats = dict(self.pre_policy_step(data))
        rewards = self.learner_rewards(data)

        # 3. GAE(lambda) with V_phi before its update.
        with torch.no_grad():
            stats_before = self.value_mean_std()
            values, next_values = self.values_of(data.obs, stats_before), self.values_of(data.next_obs, stats_before)
            advantages, returns = compute_gae(
                rewards, values, next_values, data.dones, data.continues, cfg.gamma, cfg.gae_lambda
            )
            if cfg.value_norm:
                self.track_value_targets(returns)
            v_mean, v_std = self.value_mean_std()
            targets = (returns - v_mean) / v_std
            adv = advantages
            if cfg.norm_adv:
                adv = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
            # pi_old: the parameters that sampled the rollout (unchanged since).
            logp_old = self.policy.log_prob(data.obs, data.actions)
            mean_old, log_std_old = self.policy._dist_params(data.obs)

        # 4. Policy step.
        if cfg.policy_optimizer == "trpo":
            stats.update(self.trpo_policy_step(data, adv, logp_old, mean_old, log_std_old))
        else:
            stats.update(self.ppo_policy_step(data, adv, logp_old))

        # 5. Value regression on the GAE returns.
        v_losses = []
        for _ in range(cfg.value_epochs):
            perm = torch.randperm(n, generator=self.generator, device=self.device)
            for start in range(0, n, cfg.batch_size):
                idx = perm[start : start + cfg.batch_size]
                v_loss = 0.5 * (self.vf(data.obs[idx]) - targets[idx]).pow(2).mean()
                self.v_optimizer.zero_grad(set_to_none=True)
                v_loss.backward()
                if cfg.policy_optimizer == "ppo":
                    nn.utils.clip_grad_norm_(self.vf.parameters(), cfg.max_grad_norm)
                self.v_optimizer.step()
                v_losses.append(v_loss.detach())

        with torch.no_grad():
            mean_new, log_std_new = self.policy._dist_params(data.obs)
            kl_after = gaussian_kl(mean_old, log_std_old, mean_new, log_std_new)
        if batch is None:
            self.clear_rollout()
        self.updates += 1
        stats.update(
            {
                "loss/value": torch.stack(v_losses).mean() if v_losses else torch.zeros(()),
                "reward/learner_mean": rewards.mean(),
                "reward/env_mean": data.rewards.mean(),
                "advantage_mean": advantages.mean(),
                "value_mean": values.mean(),
                "kl": kl_after,
                "value_target_std": torch.tensor(v_std),
                "entropy": gaussian_entropy(log_std_new),
                "rollout/dropped": torch.tensor(float(self.dropped)),
            }
        )
        return stats

    def trpo_policy_step(
        self,
        data: Rollout,
        adv: torch.Tensor,
        logp_old: torch.Tensor,
        mean_old: torch.Tensor,
        log_std_old: torch.Tensor,
    ) -> Stats:
        cfg = self.cfg
        aux = self.aux_batch(None)  # one sample for the gradient and every line-search evaluation

        def objective() -> torch.Tensor:
            obj = surrogate_objective(self.policy.log_prob(data.obs, data.actions), logp_old, adv)
            if cfg.ent_coef:
                obj = obj + cfg.ent_coef * gaussian_entropy(self.policy._dist_params(data.obs)[1])
            if aux is not None:
                obj = obj - self.aux_loss(aux)
            return obj

        def kl() -> torch.Tensor:
            mean, log_std = self.policy._dist_params(data.obs)
            return gaussian_kl(mean_old, log_std_old, mean, log_std)

        with torch.no_grad():
            surrogate_before = objective()
        stats = trpo_step(
            list(self.policy.parameters()),
            objective,
            kl,
            cfg.max_kl,
            cfg.cg_iters,
            cfg.cg_damping,
            cfg.line_search_steps,
        )
        self.trpo_rejected += stats["trpo/nonfinite"]
        stats["trpo/nonfinite_total"] = self.trpo_rejected.clone()
        stats["loss/policy"] = -surrogate_before
        if aux is not None:
            with torch.no_grad():
                stats["loss/aux"] = self.aux_loss(aux)
        return stats

    def ppo_policy_step(self, data: Rollout, adv: torch.Tensor, logp_old: torch.Tensor) -> Stats:
        cfg = self.cfg
        n = data.obs.shape[0]
        pg_losses, clipfracs, aux_losses = [], [], []
        for _ in range(cfg.ppo_epochs):
            perm = torch.randperm(n, generator=self.generator, device=self.device)
            for start in range(0, n, cfg.batch_size):
                idx = perm[start : start + cfg.batch_size]
                logp = self.policy.log_prob(data.obs[idx], data.actions[idx])
                pg_loss, ratio = ppo_policy_loss(logp, logp_old[idx], adv[idx], cfg.clip_coef)
                loss = pg_loss
                if cfg.ent_coef:
                    loss = loss - cfg.ent_coef * gaussian_entropy(self.policy._dist_params(data.obs[idx])[1])
                aux = self.aux_batch(len(idx))
                if aux is not None:
                    aux_l = self.aux_loss(aux)
                    loss = loss + aux_l
                    aux_losses.append(aux_l.detach())
                self.policy_optimizer.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(self.policy.parameters(), cfg.max_grad_norm)
                self.policy_optimizer.step()
                pg_losses.append(pg_loss.detach())
                clipfracs.append(((ratio.detach() - 1.0).abs() > cfg.clip_coef).float().mean())
        stats = {"loss/policy": torch.stack(pg_losses).mean(), "ppo/clipfrac": torch.stack(clipfracs).mean()}
        if aux_losses:
            stats["loss/aux"] = torch.stack(aux_losses).mean()
        return stats

    # ---- persistence ------------------------------------------------------------------------------------
    def extra_tensors(self) -> dict[str, torch.Tensor]:
        return {"rollout_info": self.rollout_info, "value_stats": self.value_stats, "trpo_rejected": self.trpo_rejected}

    def state_dict(self) -> tuple[dict[str, torch.Tensor], dict]:
        tensors, meta = super().state_dict()
        meta["algo_state"] = {"rollout_version": self.rollout_version, "dropped": self.dropped}
        return tensors, meta

    def load_state_dict(self, tensors: dict[str, torch.Tensor], meta: dict) -> None:
        has_norm = "module.policy.obs_norm.mean" in tensors
        if has_norm != self.cfg.obs_norm:
            written, this = ("true", "false") if has_norm else ("false", "true")
            raise ValueError(
                f"the checkpoint was written with obs_norm={written}, this run has obs_norm={this}: "
                f"resume it with obs_norm={written} (dac-train --set obs_norm={written})"
            )
        super().load_state_dict(tensors, meta)
        state = meta["algo_state"]
        self.rollout_version = int(state["rollout_version"])
        self.dropped = int(state["dropped"])


class AdversarialOnPolicy(OnPolicyAlgorithm):
    """On-policy algorithms with the occupancy discriminator D(s, a) of GAIL / POfD.

    D is `networks.Discriminator` (it returns the logit of D): trained with policy pairs labelled 1 and
    expert pairs labelled 0, i.e. max_D E_pi[log D] + E_piE[log(1 - D)] (Ho & Ermon Eq. 13; Kang et al.
    Eq. 8's inner max). Its optimum is D = rho_pi / (rho_pi + rho_E), so logit D = log rho_pi/rho_E, and
    -log D(s, a) = softplus(-logit) >= 0 is large where the pair looks expert."""

    uses_demonstrations = True

    def __init__(self, spec: EnvSpec, cfg: OnPolicyConfig, seed: int = 0):
        super().__init__(spec, cfg, seed)
        obs_dim, act_dim, action_low, action_high = spec.dims()
        self.discriminator = Discriminator(obs_dim, act_dim, tuple(cfg.disc_hidden), obs_norm=cfg.obs_norm).to(
            self.device
        )
        self.disc_optimizer = make_adam(self.discriminator.parameters(), cfg.lr)

    def set_demonstrations(self, demos: Demonstrations) -> dict[str, float]:
        self.check_demonstrations(demos, self.name, "pair")
        self.demos = demo_tensors(demos, self.device)
        return {"demos/pairs": float(len(demos)), "demos/trajectories": float(demos.n_trajectories)}

    def sample_expert(self, size: int) -> tuple[torch.Tensor, torch.Tensor]:
        assert self.demos is not None, f"set_demonstrations() must run before training {self.name}"
        idx = torch.randint(0, self.demos.obs.shape[0], (size,), generator=self.generator, device=self.device)
        return self.demos.obs[idx], self.demos.actions[idx]

    def discriminator_step(
        self,
        policy_obs: torch.Tensor,
        policy_actions: torch.Tensor,
        expert_obs: torch.Tensor,
        expert_actions: torch.Tensor,
    ) -> Stats:
        """One Adam step on the BCE: policy pairs label 1, expert pairs label 0. With cfg.obs_norm, D's own
        running observation statistics first take in both batches' states (as the GAIL reference code's
        discriminator does with generator and expert states)."""
        if self.discriminator.obs_norm is not None:
            self.discriminator.obs_norm.update(torch.cat([policy_obs, expert_obs]))
        return discriminator_step(
            self.discriminator, self.disc_optimizer, policy_obs, policy_actions, expert_obs, expert_actions
        )

    def pre_policy_step(self, data: Rollout) -> Stats:
        """w_i -> w_{i+1}: `disc_epochs` passes over the rollout, each minibatch against as many expert pairs."""
        cfg = self.cfg
        n = data.obs.shape[0]
        losses, accuracies = [], []
        for _ in range(cfg.disc_epochs):
            perm = torch.randperm(n, generator=self.generator, device=self.device)
            for start in range(0, n, cfg.disc_batch_size):
                idx = perm[start : start + cfg.disc_batch_size]
                expert_obs, expert_actions = self.sample_expert(len(idx))
                s = self.discriminator_step(data.obs[idx], data.actions[idx], expert_obs, expert_actions)
                losses.append(s["loss/discriminator"])
                accuracies.append(s["discriminator/accuracy"])
        if not losses:
            return {}
        return {
            "loss/discriminator": torch.stack(losses).mean(),
            "discriminator/accuracy": torch.stack(accuracies).mean(),
        }

    @torch.no_grad()
    def discriminator_reward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """-log D(s, a) = softplus(-logit) (>= 0), with the current (just updated) discriminator."""
        return F.softplus(-self.discriminator(obs, actions))
