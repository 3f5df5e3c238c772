"""RLPD (Ball et al. 2023, "Efficient Online Reinforcement Learning with Offline Data"): the modern anchor beside
the paper's baselines (docs/baselines.md, "RLPD").

SAC (dac_ros/algos/sac.py: tanh-Gaussian policy, automatic temperature, Polyak target critic) with
  - symmetric sampling: every batch is B - k rows of the online replay D, then k = round(offline_ratio * B) rows of
    D_E with its recorded (delayed) rewards, both drawn with the algorithm's generator, in that order;
  - a critic ensemble of n = n_critics LayerNorm Q networks, each regressed on one target per row,
        y = r + gamma (1 - d) [min_{j in Z} Q'_j(s', a') - alpha log pi(a'|s')],   a' ~ pi(.|s'),
    Z a subset of critic_subset members drawn without replacement for every critic update (the entropy term only
    with backup_entropy), and L_Q = mean over members and rows of (Q_i(s, a) - y)^2;
  - an update-to-data ratio K = updates_per_step (20): K critic updates per environment step (each `update` is
    one, on its own batch), and one actor and one temperature step per actor_update_interval (default K) critic
    updates, on the batch of the last of them, through the critic after its step:
        L_pi = mean_rows(alpha log pi(a|s) - mean_i Q_i(s, a)),   a ~ pi(.|s) reparameterised,
        L_alpha = alpha (H - H_target),   H = -mean_rows log pi(a|s) of the actor step, H_target = -scale |A|.
Draws per update, in this order and from the one generator: the replay rows, the D_E rows, the subset Z, the noise
of a', and on an actor update the noise of a. The compiled path (`graph_update` / `graph_step`) draws the same
numbers in the same order. One seed per process (no seed axis)."""

from __future__ import annotations

import numpy as np
import torch

from dac_ros.algos.base import Algorithm, Stats, make_adam
from dac_ros.algos.common.compiled import FlatParams, adam_, call, grad_and_aux, polyak_
from dac_ros.algos.common.networks import QEnsemble, TanhGaussianPolicy, normal_draws
from dac_ros.algos.common.replay import ReplayBuffer, demo_tensors
from dac_ros.config import RLPDConfig
from dac_ros.envs import EnvSpec
from dac_ros.types import Batch, Demonstrations


class RLPD(Algorithm):
    name = "rlpd"
    config_cls = RLPDConfig
    uses_demonstrations = True
    cfg: RLPDConfig
    replay: ReplayBuffer  # one seed per process: never None
    policy: TanhGaussianPolicy
    qf: QEnsemble
    qf_target: QEnsemble
    graph_optimizers = {"policy_optimizer": "policy", "q_optimizer": "qf", "alpha_optimizer": "log_alpha"}
    """compile=true: the network (or free tensor) each optimiser steps (algos/common/compiled.py, GraphUpdate)."""

    def __init__(self, spec: EnvSpec, cfg: RLPDConfig, seed: int = 0, seeds=None):
        super().__init__(spec, cfg, seed, seeds)
        obs_dim, act_dim, action_low, action_high = spec.dims()
        h = tuple(cfg.hidden)

        def networks():
            policy = TanhGaussianPolicy(obs_dim, act_dim, h, action_low, action_high)
            qf = QEnsemble(obs_dim, act_dim, h, n=cfg.n_critics, layer_norm=cfg.critic_layer_norm)
            qf_target = QEnsemble(obs_dim, act_dim, h, n=cfg.n_critics, layer_norm=cfg.critic_layer_norm)
            qf_target.load_state_dict(qf.state_dict())
            qf_target.requires_grad_(False)
            return {"policy": policy, "qf": qf, "qf_target": qf_target}

        self.add_networks(networks)
        self.log_alpha = torch.full(
            self.seed_shape, float(np.log(cfg.init_entropy_coef)), device=self.device, requires_grad=True
        )
        self.target_entropy = -float(cfg.target_entropy_scale) * act_dim
        self.policy_optimizer = make_adam(self.policy.parameters(), cfg.lr)
        self.q_optimizer = make_adam(self.qf.parameters(), cfg.lr)
        self.alpha_optimizer = make_adam([self.log_alpha], cfg.lr)
        self.warming_up = False
        """True inside warm_up: the compiled path then compiles both of its graphs (critic alone, critic + actor)."""

    def extra_tensors(self) -> dict[str, torch.Tensor]:
        return {"log_alpha": self.log_alpha}

    # ---- data -----------------------------------------------------------------------------------------------
    def set_demonstrations(self, demos: Demonstrations) -> dict[str, float]:
        """D_E with its recorded rewards: the offline half of every batch (kept as tensors, part of the state)."""
        self.check_demonstrations(demos, "RLPD")
        self.demos = demo_tensors(demos, self.device)
        return {"demos/pairs": float(len(demos)), "demos/trajectories": float(demos.n_trajectories)}

    @property
    def demo_rows_per_batch(self) -> int:
        """k: rows of each batch drawn from D_E (config.RLPDConfig.offline_ratio; 128 of 256 by default)."""
        return int(round(self.cfg.offline_ratio * self.cfg.batch_size))

    def sample(self) -> Batch:
        """B - k rows of the online replay, then k rows of D_E, drawn with the same generator in that order (the
        order of DAC's `sample_scored` with demo_batch_fraction > 0)."""
        k, gen = self.demo_rows_per_batch, self.generator
        online = self.replay.sample(self.cfg.batch_size - k, gen)
        if not k:
            return online
        d = self.demos
        if d is None:
            raise RuntimeError("RLPD: set_demonstrations() must run before training (offline_ratio > 0)")
        j = torch.randint(0, d.obs.shape[0], (k,), generator=gen, device=self.device)
        return Batch(*(torch.cat([x, y[j]]) for x, y in zip(online, d)))

    def draw_subset(self) -> torch.Tensor:
        """Z: critic_subset distinct members of the target ensemble, drawn for one critic update."""
        n = self.cfg.n_critics
        return torch.randperm(n, generator=self.generator, device=self.device)[: self.cfg.critic_subset]

    @property
    def actor_interval(self) -> int:
        """Critic updates per actor (and temperature) step: actor_update_interval, or K where that is 0."""
        return self.cfg.actor_update_interval or self.cfg.updates_per_step or 1

    def actor_due(self) -> bool:
        """Whether the update about to run also steps the actor: the last critic update of each cycle."""
        return (self.updates + 1) % self.actor_interval == 0

    @staticmethod
    def subset_params(params: dict[str, torch.Tensor], subset: torch.Tensor) -> dict[str, torch.Tensor]:
        """The members `subset` of an ensemble's parameters ([n, ...] each) as the parameters of a smaller one."""
        return {k: v.index_select(0, subset) for k, v in params.items()}

    # ---- the update (algos/common/compiled.py: its graphs compiled, or run eagerly with compile=false) ----
    def warm_up(self) -> float | None:
        """Algorithm.warm_up, compiling both graphs of the compiled path (a critic update alone, and one with the
        actor and temperature steps), so neither compiles during the run."""
        self.warming_up = True
        try:
            return super().warm_up()
        finally:
            self.warming_up = False

    def graph_update(self, run, batch: Batch | None = None) -> Stats:
        """One update (`update(batch=None)`): the sampling and every draw made here, in this order (replay and D_E
        rows, the subset, the noise of a', on an actor update that of a), and the gradient steps one graph (`run`:
        compiled, or eager): one graph for a critic update alone, one for a critic update with the actor and
        temperature steps."""

        def step(actor: bool) -> Stats:
            data = batch if batch is not None else self.sample()
            inputs = {
                "data": data,
                "subset": self.draw_subset(),
                "next_eps": normal_draws(data.actions, self.generator),
            }
            if actor:
                inputs["eps"] = normal_draws(data.actions, self.generator)
            inputs["polyak"] = (self.updates + 1) % self.cfg.target_update_interval == 0
            stats = run(inputs)
            self.updates += 1
            return stats

        if self.warming_up:  # state is restored after warm_up: compile the other graph too
            step(not self.actor_due())
        return step(self.actor_due())

    def graph_step(self, nets, extra, opts, inputs) -> Stats:
        """The losses and steps on tensors: the critic step (the target the min over the drawn subset of the target
        ensemble, soft if backup_entropy), on an actor update the policy step through the mean of the updated
        ensemble (not differentiated: frozen) and the temperature step, the Polyak step; Adam in place."""
        cfg, data = self.cfg, inputs["data"]
        policy, qf, qf_target = nets["policy"], nets["qf"], nets["qf_target"]
        alpha = extra["log_alpha"].exp()

        next_actions, next_log_pi = call(self.policy, policy, data.next_obs, eps=inputs["next_eps"])
        target = self.subset_params(qf_target.views(), inputs["subset"])
        next_q = call(self.qf_target, target, data.next_obs, next_actions).min(-2).values
        if cfg.backup_entropy:
            next_q = next_q - alpha * next_log_pi
        next_q_value = data.rewards + (1.0 - data.dones) * cfg.gamma * next_q

        def q_loss(q):
            qf_values = call(self.qf, q, data.obs, data.actions)  # [n, B]
            loss = (qf_values - next_q_value.unsqueeze(-2)).pow(2).mean()
            return loss, (loss, qf_values)

        grads, (qf_loss, qf_values) = grad_and_aux(q_loss, qf)
        adam_(qf, grads, opts["q_optimizer"])
        stats = {"loss/q": qf_loss, "q_mean": qf_values.mean(), "alpha": alpha}

        if "eps" in inputs:

            def pi_loss(p):  # through the updated ensemble's mean, which is not differentiated
                pi, log_pi = call(self.policy, p, data.obs, eps=inputs["eps"])
                q_pi = call(self.qf, qf, data.obs, pi).mean(-2)
                loss = (alpha * log_pi - q_pi).mean()
                return loss, (loss, log_pi)

            grads, (policy_loss, log_pi) = grad_and_aux(pi_loss, policy)
            adam_(policy, grads, opts["policy_optimizer"])
            entropy = -log_pi.mean()
            if cfg.autotune_entropy:
                log_alpha = FlatParams.single("log_alpha", extra["log_alpha"])

                def alpha_loss(a):
                    loss = a["log_alpha"].exp() * (entropy - self.target_entropy)
                    return loss, loss

                grads, _ = grad_and_aux(alpha_loss, log_alpha)
                adam_(log_alpha, grads, opts["alpha_optimizer"])
            stats.update({"loss/policy": policy_loss, "entropy": entropy})

        if inputs["polyak"]:
            polyak_(qf_target, qf, cfg.tau)
        return stats
