"""Policy Optimization from Demonstration (Kang, Jie & Feng 2018) and POfD+BC (Section 5.1).

POfD minimises -eta(pi_theta) + lambda1 D_JS(rho_theta, rho_E) - lambda2 H(pi_theta) through the
occupancy-measure lower bound (Kang et al. Eq. 8):
    min_theta max_w  -eta(pi_theta) + lambda1 (E_rho_theta[log D_w(s, a)] + E_rho_E[log(1 - D_w(s, a))]),
whose policy gradient is the ordinary one with the reshaped reward (their Eq. 10)
    r'(s, a) = r(s, a) - lambda1 log D_w(s, a).
Their Alg. 1, per iteration: sample a rollout with pi_theta_i; update w_i -> w_{i+1} on the BCE above; reshape
the reward with D_{w_{i+1}}; update theta with TRPO (or PPO) on r'. r is the delayed environment reward.
Interpretation: lambda1 decays geometrically per iteration, lambda1_i = max(lambda1 * decay^i, lambda1_min).

POfD+BC adds the augmented behaviour-cloning loss bc_weight * E_{(s_E, a_E) ~ D_E}[-log pi_theta(a_E|s_E)]
to the policy loss (Section 5.1's "simple combination"); the weight is constant.
"""

from __future__ import annotations

import torch

from dac_ros.algos.base import Stats
from dac_ros.algos.onpolicy import AdversarialOnPolicy, Rollout
from dac_ros.config import POfDBCConfig, POfDConfig


def pofd_reward(env_rewards: torch.Tensor, logit: torch.Tensor, lambda1: float | torch.Tensor) -> torch.Tensor:
    """r'(s, a) = r(s, a) - lambda1 log D(s, a), with log D = -softplus(-logit) (D from its logit)."""
    return env_rewards + lambda1 * torch.nn.functional.softplus(-logit)


class POfD(AdversarialOnPolicy):
    name = "pofd"
    config_cls = POfDConfig
    cfg: POfDConfig

    def lambda1(self, iteration: int | None = None) -> float:
        """lambda1 of iteration `iteration` (default: the current one, self.updates)."""
        cfg = self.cfg
        i = self.updates if iteration is None else iteration
        return max(cfg.lambda1 * cfg.lambda1_decay**i, cfg.lambda1_min)

    def learner_rewards(self, data: Rollout) -> torch.Tensor:
        with torch.no_grad():
            logit = self.discriminator(data.obs, data.actions)  # D_{w_{i+1}}: updated in pre_policy_step
        return pofd_reward(data.rewards, logit, self.lambda1())

    def update(self, batch: Rollout | None = None) -> Stats:  # type: ignore[override]  # a rollout, not a Batch
        lambda1 = self.lambda1()
        stats = super().update(batch)
        stats["pofd/lambda1"] = torch.tensor(lambda1)
        return stats

    # ---- POfD+BC: the behaviour-cloning term (bc_weight = 0 for POfD: no term) -----------------------
    def aux_batch(self, size: int | None):
        if self.cfg.bc_weight == 0:
            return None
        return self.sample_expert(self.cfg.bc_batch_size if size is None else size)

    def aux_loss(self, aux) -> torch.Tensor:
        expert_obs, expert_actions = aux
        return self.cfg.bc_weight * bc_loss(self.policy, expert_obs, expert_actions)


def bc_loss(policy, expert_obs: torch.Tensor, expert_actions: torch.Tensor) -> torch.Tensor:
    """Behaviour cloning: E_{D_E}[-log pi_theta(a_E|s_E)]."""
    return -policy.log_prob(expert_obs, expert_actions).mean()


class POfDBC(POfD):
    name = "pofd_bc"
    config_cls = POfDBCConfig
