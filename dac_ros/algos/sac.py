"""Soft Actor-Critic (Haarnoja et al. 2018; twin Q with target networks and automatic temperature).

The paper's first baseline, and the way this project trains its expert demonstrators (dense reward).

E-aware (`seeds`, docs/algorithm.md "Many seeds in one process"): for E > 1 every tensor of the update has a
seed axis in front ([E, B, .]; Q values [E, 2, B]); each loss is a per-seed mean over the batch, summed over
the seeds (never averaged: seed e's gradient is then exactly its own, and Adam is elementwise). For E = 1 there
is no seed axis and the same lines compute the single-seed losses."""

from __future__ import annotations

import numpy as np
import torch

from dac_ros.algos.base import Algorithm, Stats, make_adam
from dac_ros.algos.common.compiled import FlatParams, adam_, call, grad_and_aux, polyak_
from dac_ros.algos.common.networks import QEnsemble, TanhGaussianPolicy, normal_draws
from dac_ros.config import SACConfig
from dac_ros.envs import EnvSpec
from dac_ros.types import Batch


class SAC(Algorithm):
    name = "sac"
    config_cls = SACConfig
    cfg: SACConfig
    policy: TanhGaussianPolicy
    qf: QEnsemble
    qf_target: QEnsemble

    supports_ensemble = True
    graph_optimizers = {"policy_optimizer": "policy", "q_optimizer": "qf", "alpha_optimizer": "log_alpha"}
    """compile=true: the network (or free tensor) each optimiser steps (algos/common/compiled.py, GraphUpdate)."""

    def __init__(self, spec: EnvSpec, cfg: SACConfig, seed: int = 0, seeds=None):
        super().__init__(spec, cfg, seed, seeds)
        obs_dim, act_dim, action_low, action_high = spec.dims()
        h = tuple(cfg.hidden)

        def networks():
            policy = TanhGaussianPolicy(obs_dim, act_dim, h, action_low, action_high)
            qf = QEnsemble(obs_dim, act_dim, h, n=2)
            qf_target = QEnsemble(obs_dim, act_dim, h, n=2)
            qf_target.load_state_dict(qf.state_dict())
            qf_target.requires_grad_(False)
            return {"policy": policy, "qf": qf, "qf_target": qf_target}

        self.add_networks(networks)
        self.log_alpha = torch.full(
            self.seed_shape, float(np.log(cfg.init_entropy_coef)), device=self.device, requires_grad=True
        )
        self.target_entropy = -float(act_dim)
        self.policy_optimizer = make_adam(self.policy.parameters(), cfg.lr)
        self.q_optimizer = make_adam(self.qf.parameters(), cfg.lr)
        self.alpha_optimizer = make_adam([self.log_alpha], cfg.lr)

    def extra_tensors(self) -> dict[str, torch.Tensor]:
        return {"log_alpha": self.log_alpha}

    # ---- the update (algos/common/compiled.py: one graph, compiled, or run eagerly with compile=false) ----
    def graph_update(self, run, batch: Batch | None = None) -> Stats:
        """One update (`update(batch=None)`): the sampling and the policy noise drawn here, in this order (replay,
        then the noise of the next actions, then that of the policy loss), and the gradient step one graph
        (`run`: compiled, or eager)."""
        data = batch if batch is not None else self.sample()
        inputs = {
            "data": data,
            "next_eps": normal_draws(data.actions, self.generator),
            "eps": normal_draws(data.actions, self.generator),
            "polyak": (self.updates + 1) % self.cfg.target_update_interval == 0,
        }
        stats = run(inputs)
        self.updates += 1
        return stats

    def graph_step(self, nets, extra, opts, inputs) -> Stats:
        """The losses and steps on tensors: the Q step (soft Q target with the min of the twin target networks), the
        policy step through the updated Q (not differentiated: frozen), the temperature step, the Polyak step; every
        Adam step in place."""
        cfg, data = self.cfg, inputs["data"]
        policy, qf, qf_target = nets["policy"], nets["qf"], nets["qf_target"]
        log_alpha = FlatParams.single("log_alpha", extra["log_alpha"])
        alpha = extra["log_alpha"].exp()
        alpha_b = alpha.unsqueeze(-1)

        # soft Q target with the min of the twin target networks
        next_actions, next_log_pi = call(self.policy, policy, data.next_obs, eps=inputs["next_eps"])
        min_qf_next_target = call(self.qf_target, qf_target, data.next_obs, next_actions).min(-2).values
        min_qf_next_target = min_qf_next_target - alpha_b * next_log_pi
        next_q_value = data.rewards + (1.0 - data.dones) * cfg.gamma * min_qf_next_target

        def q_loss(q):
            qf_values = call(self.qf, q, data.obs, data.actions)  # [(E,) 2, B]
            loss = 0.5 * (qf_values - next_q_value.unsqueeze(-2)).pow(2).mean(-1).sum(-1)
            return loss.sum(), (loss, qf_values)

        grads, (qf_loss, qf_values) = grad_and_aux(q_loss, qf)
        adam_(qf, grads, opts["q_optimizer"])

        def pi_loss(p):  # reparameterised through the updated Q networks, which are not differentiated
            pi, log_pi = call(self.policy, p, data.obs, eps=inputs["eps"])
            min_qf_pi = call(self.qf, qf, data.obs, pi).min(-2).values
            loss = (alpha_b * log_pi - min_qf_pi).mean(-1)
            return loss.sum(), (loss, log_pi)

        grads, (policy_loss, log_pi) = grad_and_aux(pi_loss, policy)
        adam_(policy, grads, opts["policy_optimizer"])

        if cfg.autotune_entropy:

            def alpha_loss(a):
                loss = -(a["log_alpha"].unsqueeze(-1) * (log_pi + self.target_entropy)).mean(-1)
                return loss.sum(), loss

            grads, _ = grad_and_aux(alpha_loss, log_alpha)
            adam_(log_alpha, grads, opts["alpha_optimizer"])

        if inputs["polyak"]:
            polyak_(qf_target, qf, cfg.tau)
        return {
            "loss/q": qf_loss,
            "loss/policy": policy_loss,
            "alpha": alpha,
            "q_mean": qf_values.mean((-2, -1)),
            "entropy": -log_pi.mean(-1),
        }
