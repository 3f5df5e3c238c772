"""Deep Deterministic Policy Gradient from Demonstrations (Vecerik et al. 2017), a Section 5.1 baseline.

DDPG (Lillicrap et al. 2015: deterministic actor mu_theta, critic Q_phi, Polyak targets mu', Q') with
  - D_E kept permanently in a prioritised replay beside the agent's transitions (dac_ros/algos/common/prioritized.py),
    P(i) ~ p_i^alpha, p_i = |delta_i| + eps (+ eps_D for demonstrations), importance weights w_i;
  - 1-step and n-step TD losses on the same sample,
        y_1 = r_t + gamma (1 - d_t) Q'(s_{t+1}, mu'(s_{t+1}))
        y_n = sum_{k<n'} gamma^k r_{t+k} + gamma^{n'} (1 - d_{t+n'}) Q'(s_{t+n'}, mu'(s_{t+n'}))
        L_critic = E_w[(y_1 - Q)^2] + lambda_1 E_w[(y_n - Q)^2] + lambda_2 ||W_Q||^2
        L_actor  = -E[Q(s, mu(s))] + lambda_actor ||W_mu||^2
    (n' <= n: the window stops at the episode's end; E_w: mean weighted by w_i);
  - optional pre-training on D_E alone (pretrain_updates), run at the first update.
n-step windows are built in observe() from consecutive transitions of the same episode (and for D_E from
consecutive rows of the same trajectory), so a transition enters the replay once its window is complete
(n - 1 steps later, or at the episode's end). Rewards are the delayed ones (also for D_E, as recorded).
"""

from __future__ import annotations

from collections import deque

import numpy as np
import torch
from torch import nn

from dac_ros.algos.base import Algorithm, Stats, make_adam
from dac_ros.algos.common.compiled import adam_, call, grad_and_aux, polyak_
from dac_ros.algos.common.networks import DeterministicPolicy, QEnsemble
from dac_ros.algos.common.nstep import NStepBuilder, StepRecord, demonstration_records
from dac_ros.algos.common.prioritized import PrioritizedBatch, PrioritizedReplay
from dac_ros.config import DDPGfDConfig
from dac_ros.envs import EnvSpec
from dac_ros.types import Batch, Demonstrations, Transition

__all__ = ["DDPGfD", "NStepBuilder", "StepRecord", "demonstration_records"]


def l2_weights(weights: list[nn.Parameter]) -> torch.Tensor:
    """||W||^2: the sum of squares of the weight matrices."""
    return torch.stack([w.pow(2).sum() for w in weights]).sum()


class DDPGfD(Algorithm):
    name = "ddpgfd"
    config_cls = DDPGfDConfig
    uses_demonstrations = True
    cfg: DDPGfDConfig
    replay: PrioritizedReplay
    graph_optimizers = {"policy_optimizer": "policy", "q_optimizer": "qf"}
    """compile=true: the network each optimiser steps (dac_ros/algos/common/compiled.py, GraphUpdate)."""

    def __init__(self, spec: EnvSpec, cfg: DDPGfDConfig, seed: int = 0):
        super().__init__(spec, cfg, seed)
        obs_dim, act_dim, action_low, action_high = spec.dims()
        h = tuple(cfg.hidden)
        self.policy = DeterministicPolicy(obs_dim, act_dim, h, action_low, action_high).to(self.device)
        self.policy_target = DeterministicPolicy(obs_dim, act_dim, h, action_low, action_high).to(self.device)
        self.policy_target.load_state_dict(self.policy.state_dict())
        self.qf = QEnsemble(obs_dim, act_dim, h, n=1).to(self.device)
        self.qf_target = QEnsemble(obs_dim, act_dim, h, n=1).to(self.device)
        self.qf_target.load_state_dict(self.qf.state_dict())
        self.policy_target.requires_grad_(False)
        self.qf_target.requires_grad_(False)
        self.policy_optimizer = make_adam(self.policy.parameters(), cfg.lr)
        self.q_optimizer = make_adam(self.qf.parameters(), cfg.lr)
        self.nstep = NStepBuilder(cfg.n_step, cfg.gamma)
        self.pretrain_steps = 0

    def make_replay(self) -> PrioritizedReplay:
        """D_E and the agent's transitions in one prioritised buffer (Vecerik et al.)."""
        cfg = self.cfg
        return PrioritizedReplay(
            self.obs_dim, self.act_dim, cfg.replay_size, self.device, cfg.per_alpha, cfg.per_eps, cfg.per_eps_demo
        )

    def warm_up_replay(self, data: Batch) -> PrioritizedReplay:
        """Algorithm.warm_up: the transitions of `data` as 1-step rows of the prioritised buffer."""
        replay = self.make_replay()
        for i in range(data.obs.shape[0]):
            row = (data.obs[i], data.actions[i], float(data.rewards[i]), data.next_obs[i], bool(data.dones[i]))
            replay.add(*row, *row[2:], self.cfg.gamma)
        return replay

    # ---- data ---------------------------------------------------------------------------------------
    def set_demonstrations(self, demos: Demonstrations) -> dict[str, float]:
        self.check_demonstrations(demos, "DDPGfD")
        builder = NStepBuilder(self.cfg.n_step, self.cfg.gamma)
        rows: list[tuple] = []
        for rec in demonstration_records(demos):
            rows += builder.push(rec)
        rows += builder.flush()
        self.replay.set_demonstrations(rows)
        return {"demos/pairs": float(len(rows)), "demos/trajectories": float(demos.n_trajectories)}

    def observe(self, transition: Transition) -> None:
        t = transition
        rec = StepRecord(
            np.asarray(t.obs, dtype=np.float32),
            np.asarray(t.action, dtype=np.float32),
            float(t.reward),
            np.asarray(t.next_obs, dtype=np.float32),
            bool(t.terminated),
            bool(t.truncated),
            int(t.episode_id),
            int(t.step),
        )
        for row in self.nstep.push(rec):
            self.replay.add(*row)

    def beta(self) -> float:
        """Importance-sampling exponent, linear from per_beta0 to 1 over per_beta_updates updates."""
        frac = min(1.0, self.updates / max(1, self.cfg.per_beta_updates))
        return self.cfg.per_beta0 + frac * (1.0 - self.cfg.per_beta0)

    # ---- learning -----------------------------------------------------------------------------------
    def prioritized(self, data: Batch | PrioritizedBatch) -> PrioritizedBatch:
        """A plain batch as a PrioritizedBatch: 1-step only, unit weights, no priorities."""
        if isinstance(data, PrioritizedBatch):
            return data
        ones = torch.ones_like(data.rewards)
        return PrioritizedBatch(
            *data,
            data.rewards,
            data.next_obs,
            data.dones,
            self.cfg.gamma * ones,
            ones,
            None,
            torch.zeros_like(data.rewards),
        )

    # ---- the update (algos/common/compiled.py: one graph, compiled, or run eagerly with compile=false) ----
    def graph_update(self, run, batch: Batch | PrioritizedBatch | None = None) -> Stats:
        """One update (`update(batch=None)`; pre-training on D_E alone first, at the first update, when
        pretrain_updates > 0): the prioritised sampling (its float totals and beta change every update) and the
        priority update done here, and each gradient step one graph (`run`: compiled, or eager)."""

        def learn(data: Batch | PrioritizedBatch) -> Stats:
            data = self.prioritized(data)
            stats = run({"data": data._replace(indices=None)})
            td_abs = stats.pop("td_abs")
            if data.indices is not None:  # p_i = |delta_1| + eps (+ eps_D)
                self.replay.update_priorities(data.indices, td_abs)
            return stats

        stats: Stats = {}
        if self.pretrain_steps < self.cfg.pretrain_updates and self.replay.n_demo:
            pre: Stats = {}
            while self.pretrain_steps < self.cfg.pretrain_updates:
                pre = learn(self.replay.sample(self.cfg.batch_size, self.generator, self.beta(), demo_only=True))
                self.pretrain_steps += 1
            stats.update({f"pretrain/{k}": v for k, v in pre.items()})
        data = batch if batch is not None else self.replay.sample(self.cfg.batch_size, self.generator, self.beta())
        stats.update(learn(data))
        self.updates += 1
        return stats

    def graph_step(self, nets, extra, opts, inputs) -> Stats:
        """The losses and steps on tensors: the critic step (1-step and n-step targets from the target actor and
        critic, importance-weighted, L2), the actor step (deterministic policy gradient) through the updated critic
        (not differentiated: frozen), the Polyak steps; every Adam step in place."""
        cfg, data = self.cfg, inputs["data"]
        policy, qf, policy_target, qf_target = (nets[k] for k in ("policy", "qf", "policy_target", "qf_target"))
        w = data.weights

        def target(obs):  # Q'(s, mu'(s))
            return call(self.qf_target, qf_target, obs, call(self.policy_target, policy_target, obs)[0])[0]

        y_1 = data.rewards + (1.0 - data.dones) * cfg.gamma * target(data.next_obs)
        y_n = data.n_rewards + (1.0 - data.n_dones) * data.n_discounts * target(data.n_next_obs)

        def critic_loss(p):
            q = call(self.qf, p, data.obs, data.actions)[0]
            td_1, td_n = y_1 - q, y_n - q
            loss_1 = (w * td_1.pow(2)).mean()
            loss_n = (w * td_n.pow(2)).mean()
            critic_l2 = l2_weights([v for k, v in p.items() if k.endswith("weight")])
            loss = loss_1 + cfg.n_step_loss_weight * loss_n + cfg.critic_l2 * critic_l2
            return loss, (loss, loss_1, loss_n, q, td_1)

        grads, (q_loss, loss_1, loss_n, q, td_1) = grad_and_aux(critic_loss, qf)
        adam_(qf, grads, opts["q_optimizer"])

        def actor_loss(p):
            q_pi = call(self.qf, qf, data.obs, call(self.policy, p, data.obs)[0])[0]
            loss = -q_pi.mean() + cfg.actor_l2 * l2_weights([v for k, v in p.items() if k.endswith("weight")])
            return loss, loss

        grads, policy_loss = grad_and_aux(actor_loss, policy)
        adam_(policy, grads, opts["policy_optimizer"])

        polyak_(qf_target, qf, cfg.tau)
        polyak_(policy_target, policy, cfg.tau)
        return {
            "loss/q": q_loss,
            "loss/q_1step": loss_1,
            "loss/q_nstep": loss_n,
            "loss/policy": policy_loss,
            "q_mean": q.mean(),
            "replay/demo_fraction": data.is_demo.mean(),
            "per/weight_mean": w.mean(),
            "td_abs": td_1.abs(),
        }

    # ---- persistence --------------------------------------------------------------------------------
    def state_dict(self) -> tuple[dict[str, torch.Tensor], dict]:
        tensors, meta = super().state_dict()
        meta["algo_state"] = {
            "nstep_pending": [r.to_json() for r in self.nstep.pending],
            "pretrain_steps": self.pretrain_steps,
        }
        return tensors, meta

    def load_state_dict(self, tensors: dict[str, torch.Tensor], meta: dict) -> None:
        super().load_state_dict(tensors, meta)
        state = meta["algo_state"]
        self.nstep.pending = deque(StepRecord.from_json(d) for d in state["nstep_pending"])
        self.pretrain_steps = int(state["pretrain_steps"])
