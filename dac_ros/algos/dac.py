"""Demonstration Actor Critic (Section 4.2, Algorithm 1).

Networks: policy pi_theta (tanh-Gaussian, Eq. 12), value V_phi with a Polyak target, Q_phi (twin by
default, min taken, as the SAC code DAC builds on; `twin_q=False` gives the paper's single Q),
discriminator D_w(s, a) (Theorem 2) and the RND support estimate (Eq. 14-15).

Interpretations (each a config field, see docs/algorithm.md):
- the augmented reward is ind(s) * clip(M - log D/(1-D), 0, M) (Eq. 9 with Appendix D's clip);
- alpha scales the extrinsic reward inside the Q target (Eq. 10), Table 1's "extrinsic reward scale";
- Eq. 13 uses the raw logit, clipped to +-disc_logit_clip only as a numerical guard;
- no entropy term outside the support by default (Eq. 9/13 have none); entropy_outside_support adds one.

E-aware as SAC (`seeds`, docs/algorithm.md "Many seeds in one process"): for E > 1 every tensor has a seed
axis in front, each loss is a per-seed batch mean summed over the seeds, D_E is sampled per seed with that
seed's generator, and the RND predictor of Eq. 14 is fitted per seed, as that seed alone would fit it.
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from dac_ros.algos.base import Algorithm, Stats, make_adam
from dac_ros.algos.common.compiled import adam_, call, grad_and_aux, polyak_
from dac_ros.algos.common.networks import (
    Discriminator,
    QEnsemble,
    RNDSupport,
    TanhGaussianPolicy,
    VNetwork,
    discriminator_loss,
    normal_draws,
)
from dac_ros.algos.common.nstep import NStep, nstep_rows
from dac_ros.algos.common.replay import ScoredReplay, demo_tensors
from dac_ros.config import DACConfig, DACPlusConfig
from dac_ros.envs import EnvSpec
from dac_ros.types import Batch, Demonstrations


class DAC(Algorithm):
    name = "dac"
    config_cls = DACConfig
    uses_demonstrations = True
    cfg: DACConfig
    replays: list[ScoredReplay]
    policy: TanhGaussianPolicy
    qf: QEnsemble
    vf: VNetwork
    vf_target: VNetwork
    discriminator: Discriminator
    support: RNDSupport
    _scorers: list[nn.Module | None] | None
    _demo_rows: list[tuple[Batch, NStep | None, torch.Tensor] | None] | None

    supports_ensemble = True
    graph_optimizers = {
        "policy_optimizer": "policy",
        "q_optimizer": "qf",
        "v_optimizer": "vf",
        "disc_optimizer": "discriminator",
    }
    """compile=true: the network each optimiser steps (dac_ros/algos/common/compiled.py, GraphUpdate)."""

    def __init__(self, spec: EnvSpec, cfg: DACConfig, seed: int = 0, seeds=None):
        super().__init__(spec, cfg, seed, seeds)
        if cfg.disc_form == "log_pi_e" and cfg.exact_log_pi:
            raise ValueError(
                "DACConfig: exact_log_pi=true with disc_form=log_pi_e: that form already uses the exact "
                "log pi in Eq. 9 and Eq. 13; set exact_log_pi=false"
            )
        obs_dim, act_dim, action_low, action_high = spec.dims()
        h = tuple(cfg.hidden)

        def networks():
            nets: dict[str, nn.Module] = {}  # in this order: each draws from torch's RNG
            nets["policy"] = TanhGaussianPolicy(obs_dim, act_dim, h, action_low, action_high)
            ln = cfg.critic_layer_norm  # config.DACConfig.critic_layer_norm
            nets["qf"] = QEnsemble(obs_dim, act_dim, h, n=2 if cfg.twin_q else 1, layer_norm=ln)
            nets["vf"] = VNetwork(obs_dim, h, layer_norm=ln)
            vf_target = VNetwork(obs_dim, h, layer_norm=ln)
            vf_target.load_state_dict(nets["vf"].state_dict())
            vf_target.requires_grad_(False)
            nets["vf_target"] = vf_target
            nets["discriminator"] = Discriminator(obs_dim, act_dim, tuple(cfg.disc_hidden))
            nets["support"] = RNDSupport(obs_dim, tuple(cfg.rnd_hidden), cfg.rnd_output_dim, cfg.rnd_normalize)
            if cfg.eval_policy_tau > 0:  # config.DACConfig.eval_policy_tau: a copy, no draw from torch's RNG
                nets["policy_average"] = copy.deepcopy(nets["policy"]).requires_grad_(False)
            return nets

        self.add_networks(networks)
        self.policy_optimizer = make_adam(self.policy.parameters(), cfg.lr)
        self.q_optimizer = make_adam(self.qf.parameters(), cfg.lr)
        self.v_optimizer = make_adam(self.vf.parameters(), cfg.lr)
        self.disc_optimizer = make_adam(self.discriminator.parameters(), cfg.lr)

    def make_replay(self) -> ScoredReplay:
        """Uniform replay D with each row's support indicator (Eq. 15) stored beside it (ScoredReplay), and its
        n-step return where n_step > 1."""
        return ScoredReplay(
            self.obs_dim, self.act_dim, self.cfg.replay_size, self.device, self.cfg.n_step, self.cfg.gamma
        )

    # ---- Algorithm 1, line 2: the support estimate from D_E --------------------------------------
    def set_demonstrations(self, demos: Demonstrations, member: int = 0) -> dict[str, float]:
        """D_E of seed `member` (0 for E = 1) and its support estimate, fitted with that seed's generator."""
        self.check_demonstrations(demos, "DAC")
        d = self.demo_sets[member] = demo_tensors(demos, self.device)
        support = self.member_module("support", member)
        assert isinstance(support, RNDSupport)
        losses = support.fit(
            d.obs,
            self.cfg.rnd_epochs,
            self.cfg.lr,
            self.cfg.batch_size,
            self.generators[member],
            window=self.cfg.rnd_fit_window,
            on_epoch=self.fit_progress,
        )  # Eq. 14
        self.put_member_module("support", member, support)
        self._scorers = self._demo_rows = None
        replay = self.replays[member]
        if isinstance(replay, ScoredReplay):
            replay.unscore_all()  # scored by the previous fit
        with torch.no_grad():
            ind = support(d.obs, self.support_mu)
        return {"rnd/final_loss": losses[-1] if losses else float("nan"), "rnd/support_on_demos": float(ind.mean())}

    def sample_demos(self) -> Batch:
        """A batch of D_E per seed, drawn with the seed's generator ([B, .], or [E, B, .])."""
        assert all(d is not None for d in self.demo_sets), "set_demonstrations() must run before training DAC"

        def draw(e: int) -> Batch:
            d = self.demo_sets[e]
            assert d is not None
            idx = torch.randint(
                0, d.obs.shape[0], (self.cfg.batch_size,), generator=self.generators[e], device=self.device
            )
            return Batch(*(t[idx] for t in d))

        return self.per_seed(draw)

    @property
    def support_mu(self) -> float:
        """mu of Eq. 15: Table 1's, times mu_factor (1 by default; config.DACConfig.mu_factor)."""
        return self.cfg.mu * self.cfg.mu_factor

    def support_indicator(self, obs: torch.Tensor) -> torch.Tensor:
        """Eq. 15: 1[s in supp rho_E] ~ exp(-mu ||f_hat(s) - f(s)||^2)."""
        with torch.no_grad():
            return self.support(obs, self.support_mu)

    def kl_reward(self, ind: torch.Tensor, logit: torch.Tensor) -> torch.Tensor:
        """Augmented reward ind(s) * (M - log D/(1-D)), clipped to (0, M) (Eq. 9, Appendix D)."""
        return ind * (self.cfg.M - logit).clamp(0.0, self.cfg.M)

    # ---- Eq. 15 once per stored state ----------------------------------------------------------------------
    def _scorer(self, e: int) -> torch.nn.Module:
        """Seed e's support estimate as a single-seed module (E = 1: the network itself; otherwise a copy of
        its slice, kept until the next fit or load)."""
        if self.n_seeds == 1:
            return self.support
        scorers = getattr(self, "_scorers", None)
        if scorers is None:
            scorers = self._scorers = [None] * self.n_seeds
        scorer = scorers[e]
        if scorer is None:
            scorer = scorers[e] = copy.deepcopy(self.member_module("support", e))
        return scorer

    def score_pending(self, e: int) -> None:
        """Eq. 15's indicator of every row of seed e's replay added since it was last scored, each row on its
        own (a batch of one: the value of a row is the same whenever and with whatever it is scored, so an
        interrupted run resumed from its checkpoint reads exactly what it would have computed)."""
        replay = self.replays[e]
        if not replay.pending:
            return
        support, mu = self._scorer(e), self.support_mu
        with torch.no_grad():
            for i in replay.pending:
                replay.score[i] = support(replay.obs[i : i + 1], mu)[0]
        replay.pending = []

    @property
    def demo_rows_per_batch(self) -> int:
        """Rows of each policy/V/Q batch drawn from D_E (config.DACConfig.demo_batch_fraction; 0 by default)."""
        return int(round(self.cfg.demo_batch_fraction * self.cfg.batch_size))

    def demo_rows(self, e: int) -> tuple[Batch, NStep | None, torch.Tensor]:
        """Seed e's D_E as rows of the critic's batches: its transitions with their recorded (delayed) rewards,
        their n-step returns where n_step > 1 (nstep.nstep_rows), and the support indicator of their states
        (Eq. 15, fixed after Eq. 14's fit). Built once per fit or load, from D_E and the support estimate alone."""
        demo_rows = getattr(self, "_demo_rows", None)
        if demo_rows is None:
            demo_rows = self._demo_rows = [None] * self.n_seeds
        cached = demo_rows[e]
        if cached is None:
            d = self.demo_sets[e]
            assert d is not None, "set_demonstrations() must run before training DAC"
            rows, nstep = nstep_rows(d, self.cfg.n_step, self.cfg.gamma) if self.cfg.n_step > 1 else (d, None)
            with torch.no_grad():
                score = self._scorer(e)(rows.obs, self.support_mu)
            cached = demo_rows[e] = (rows, nstep, score)
        return cached

    def sample_scored(self) -> tuple[Batch, torch.Tensor, NStep | None]:
        """A replay batch per seed (as `sample`, the same draws), the support indicator of its states, read
        from the replay's scores (Eq. 15 is a function of s alone with the RND estimate fixed after Eq. 14's
        fit: each state's indicator computed once when first sampled, not in every update it is drawn in), and
        the rows' n-step returns (None for n_step = 1). With demo_batch_fraction > 0 the batch's last rows are
        D_E's, drawn after the replay's rows with the same generator."""
        k, parts = self.demo_rows_per_batch, []
        for e in range(self.n_seeds):
            self.score_pending(e)
            replay, gen = self.replays[e], self.generators[e]
            idx = replay.sample_indices(self.cfg.batch_size - k, gen)
            part = (replay.batch(idx), replay.score[idx], replay.nstep(idx))
            if k:
                rows, nstep, score = self.demo_rows(e)
                j = torch.randint(0, rows.obs.shape[0], (k,), generator=gen, device=self.device)
                cat = lambda a, b, j=j: type(a)(*(torch.cat([x, y[j]]) for x, y in zip(a, b)))  # noqa: E731
                part = (
                    cat(part[0], rows),
                    torch.cat([part[1], score[j]]),
                    cat(part[2], nstep) if nstep is not None else None,
                )
            parts.append(part)
        if self.n_seeds == 1:
            return parts[0]

        def stack(xs):  # the records' fields stacked on a new seed axis, the record's type kept
            return type(xs[0])(*(torch.stack(f) for f in zip(*xs)))

        nsteps = [p[2] for p in parts]
        return (
            stack([p[0] for p in parts]),
            torch.stack([p[1] for p in parts]),
            stack(nsteps) if nsteps[0] is not None else None,
        )

    def batch_and_support(
        self, batch: Batch | None, nstep: NStep | None = None
    ) -> tuple[Batch, torch.Tensor, NStep | None]:
        """(batch, its support indicator, its n-step part): sampled with stored scores, or `batch` given (with its
        `nstep`, or None: Eq. 10's 1-step target) and scored now."""
        if batch is None:
            return self.sample_scored()
        return batch, self.support_indicator(batch.obs), nstep

    def q_target(self, data: Batch, nstep: NStep | None, v_target) -> torch.Tensor:
        """Eq. 10: Q_hat = alpha * r + gamma * (1 - d) V_target(s') (alpha: Table 1's extrinsic reward scale); with
        n_step > 1, alpha * sum_{k<n'} gamma^k r_{t+k} + gamma^{n'} (1 - d_{t+n'}) V_target(s_{t+n'})
        (config.DACConfig.n_step). `v_target`: s -> V_target(s)."""
        cfg = self.cfg
        if nstep is None:
            return cfg.alpha * data.rewards + (1.0 - data.dones) * cfg.gamma * v_target(data.next_obs)
        return cfg.alpha * nstep.rewards + (1.0 - nstep.dones) * nstep.discounts * v_target(nstep.next_obs)

    def penalty_draws(self, like: torch.Tensor) -> torch.Tensor | None:
        """u ~ U(0, 1) per discriminator pair of the gradient penalty ([.., B, 1], per seed from its generator);
        None (nothing drawn) when disc_grad_penalty is 0."""
        if self.cfg.disc_grad_penalty <= 0:
            return None
        shape = (*like.shape[-2:-1], 1)
        draw = lambda g: torch.rand(shape, generator=g, dtype=like.dtype, device=like.device)  # noqa: E731
        if self.n_seeds == 1:
            return draw(self.generator)
        return torch.stack([draw(g) for g in self.generators])

    def grad_penalty(
        self, logit_fn, obs: torch.Tensor, policy_actions: torch.Tensor, expert_actions: torch.Tensor, u: torch.Tensor
    ) -> torch.Tensor:
        """config.DACConfig.disc_grad_penalty's term, one per seed: E[||d/da logit(s, a_u)||^2], a_u = u a_pi +
        (1 - u) a_E, differentiable in the discriminator's parameters (`logit_fn`: (s, a) -> log D/(1-D))."""
        a_u = u * policy_actions + (1.0 - u) * expert_actions
        grad = torch.func.grad(lambda a: logit_fn(obs, a).sum())(a_u)
        return grad.pow(2).sum(-1).mean(-1)

    def with_average(self, tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """`tensors` of a checkpoint, with a policy average (config.DACConfig.eval_policy_tau) starting at the
        checkpoint's policy where this run keeps one and the checkpoint has none (written with tau = 0)."""
        if not hasattr(self, "policy_average") or any(k.startswith("module.policy_average.") for k in tensors):
            return tensors
        head = "module.policy."
        average = {"module.policy_average." + k[len(head) :]: v for k, v in tensors.items() if k.startswith(head)}
        return {**tensors, **average}

    def load_state_dict(self, tensors, meta) -> None:
        super().load_state_dict(self.with_average(tensors), meta)
        self._scorers = self._demo_rows = None

    def load_member_state_dict(self, e, tensors, meta) -> None:
        super().load_member_state_dict(e, self.with_average(tensors), meta)
        self._scorers = self._demo_rows = None

    def log_ratio(self, out: torch.Tensor, log_pi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(logit log D/(1-D) for Eq. 9's reward, the log pi/pi_E that Eq. 13's KL term differentiates) from the
        discriminator's output `out` at the policy's actions and their exact log pi (config.DACConfig.disc_form;
        'ratio' with its clip and the exact_log_pi switch, 'log_pi_e': log pi - g_w, unclipped)."""
        cfg = self.cfg
        if cfg.disc_form == "log_pi_e":
            return log_pi.detach() - out, log_pi - out
        log_ratio = out.clamp(-cfg.disc_logit_clip, cfg.disc_logit_clip)
        if cfg.exact_log_pi:  # same value; the exact path gradient of log pi added (config.DACConfig.exact_log_pi)
            log_ratio = log_ratio + (log_pi - log_pi.detach())
        return out, log_ratio

    # ---- the update (algos/common/compiled.py: one graph, compiled, or run eagerly with compile=false) ----
    def graph_update(
        self, run, batch: Batch | None = None, demo_batch: Batch | None = None, nstep: NStep | None = None
    ) -> Stats:
        """One update (`update(batch=None, demo_batch=None, nstep=None)`; a given `batch` is scored by Eq. 15 here
        and, without `nstep`, gets Eq. 10's 1-step target): the sampling and the noise drawn here, in this order
        (per discriminator step a D_E batch, then the noise of its policy actions, then the gradient penalty's u;
        then the replay batch, then the noise of Eq. 12), and the gradient step one graph (`run`: compiled, or
        eager)."""
        demos = []
        for _ in range(self.cfg.disc_updates_per_step):
            d = demo_batch if demo_batch is not None else self.sample_demos()
            eps = normal_draws(d.actions, self.generator)
            demos.append((d, eps, self.penalty_draws(d.actions)))
        data, ind, nstep = self.batch_and_support(batch, nstep)
        inputs = {
            "demos": demos,
            "data": data,
            "ind": ind,
            "nstep": nstep,
            "eps": normal_draws(data.actions, self.generator),
        }
        if self.cfg.kl_decay_updates > 0:  # a tensor: a float would be a constant of the graph, recompiled per value
            inputs["kl_weight"] = torch.tensor(self.kl_weight(), dtype=data.obs.dtype, device=data.obs.device)
        stats = run(inputs)
        self.updates += 1
        return stats

    def kl_weight(self, update: int | None = None) -> float:
        """w of Eq. 9's augmented reward and Eq. 13's KL term at update `update` (default: the next one):
        1 - (1 - kl_final_weight) min(1, update / kl_decay_updates); 1 where kl_decay_updates is 0
        (config.DACConfig.kl_decay_updates)."""
        cfg = self.cfg
        if cfg.kl_decay_updates <= 0:
            return 1.0
        i = self.updates if update is None else update
        return 1.0 - (1.0 - cfg.kl_final_weight) * min(1.0, i / cfg.kl_decay_updates)

    def graph_step(self, nets, extra, opts, inputs) -> Stats:
        """Algorithm 1's losses and steps on tensors, in this order: discriminator (Theorem 2, line 6), policy
        (Eq. 13) through the updated discriminator and Q (not differentiated: frozen), V (Eq. 9), Q (Eq. 10), Polyak
        of V_target; every Adam step in place."""
        cfg, data = self.cfg, inputs["data"]
        policy, qf, vf, vf_target, disc = (nets[k] for k in ("policy", "qf", "vf", "vf_target", "discriminator"))
        stats: Stats = {}
        for d, eps, u in inputs["demos"]:  # Algorithm 1 line 6: policy actions (label 1) against expert actions (0)
            policy_actions, log_pi_d = call(self.policy, policy, d.obs, eps=eps)
            offset = (
                torch.cat([log_pi_d, call(self.policy, policy, d.obs, d.actions, method="log_prob")], -1)
                if cfg.disc_form == "log_pi_e"
                else None
            )  # config.DACConfig.disc_form

            def disc_loss(w, d=d, policy_actions=policy_actions, u=u, offset=offset):
                # one forward over both action sets (concatenated along the batch): half the matmuls, the
                # same losses as two calls up to float rounding
                n = d.obs.shape[-2]
                logits = call(
                    self.discriminator, w, torch.cat([d.obs, d.obs], -2), torch.cat([policy_actions, d.actions], -2)
                )
                if offset is not None:
                    logits = offset - logits
                logit_policy, logit_expert = logits[..., :n], logits[..., n:]
                loss = discriminator_loss(logit_policy, logit_expert)
                total = loss
                if u is not None:  # config.DACConfig.disc_grad_penalty
                    penalty = self.grad_penalty(
                        lambda s, a: call(self.discriminator, w, s, a), d.obs, policy_actions, d.actions, u
                    )
                    total = loss + cfg.disc_grad_penalty * penalty
                return total.sum(), (loss, logit_policy, logit_expert)

            grads, (loss, logit_policy, logit_expert) = grad_and_aux(disc_loss, disc)
            adam_(disc, grads, opts["disc_optimizer"])
            accuracy = 0.5 * ((logit_policy > 0).float().mean(-1) + (logit_expert < 0).float().mean(-1))
            stats.update({"loss/discriminator": loss, "discriminator/accuracy": accuracy})

        ind = inputs["ind"]  # Eq. 15 of each state, stored in the replay (sample_scored)
        kl_w = inputs.get("kl_weight")  # config.DACConfig.kl_decay_updates: None is w = 1, the terms as written

        def pi_loss(p):
            actions_pi, log_pi, mean_pi, log_std_pi = call(
                self.policy, p, data.obs, method="sample", eps=inputs["eps"]
            )  # Eq. 12
            # log D/(1-D) ~ log pi/pi_E
            logit_pi, log_ratio = self.log_ratio(call(self.discriminator, disc, data.obs, actions_pi), log_pi)
            q_pi = call(self.qf, qf, data.obs, actions_pi).min(-2).values
            # Eq. 13: J_pi = E[ind(s) * log D/(1-D) - Q(s, f_theta(eps; s))]
            loss = -q_pi
            if cfg.use_kl_policy_loss:
                loss = loss + (ind * log_ratio if kl_w is None else kl_w * ind * log_ratio)
            if cfg.entropy_outside_support > 0:
                loss = loss + cfg.entropy_outside_support * (1.0 - ind) * log_pi
            loss = loss.mean(-1)
            if cfg.policy_reg > 0:
                loss = loss + cfg.policy_reg * 0.5 * (log_std_pi.pow(2).mean((-2, -1)) + mean_pi.pow(2).mean((-2, -1)))
            return loss.sum(), (loss, log_pi, logit_pi, q_pi, log_std_pi)

        grads, (policy_loss, log_pi, logit_pi, q_pi, log_std_pi) = grad_and_aux(pi_loss, policy)
        adam_(policy, grads, opts["policy_optimizer"])
        if "policy_average" in nets:  # config.DACConfig.eval_policy_tau: the evaluated policy follows theta
            polyak_(nets["policy_average"], policy, cfg.eval_policy_tau)

        # Eq. 9: V target E_a~pi[Q(s, a) + ind(s) (M - log D/(1-D))], augmented reward clipped to (0, M).
        kl_reward = self.kl_reward(ind, logit_pi)
        v_target = q_pi
        if cfg.use_kl_reward:
            v_target = v_target + (kl_reward if kl_w is None else kl_w * kl_reward)
        if cfg.entropy_outside_support > 0:
            v_target = v_target - cfg.entropy_outside_support * (1.0 - ind) * log_pi

        def v_loss_fn(w):
            loss = 0.5 * (call(self.vf, w, data.obs) - v_target).pow(2).mean(-1)
            return loss.sum(), loss

        grads, v_loss = grad_and_aux(v_loss_fn, vf)
        adam_(vf, grads, opts["v_optimizer"])

        # Eq. 10: Q_hat = alpha * r + gamma * E[V_target(s')]
        q_hat = self.q_target(data, inputs["nstep"], lambda s: call(self.vf_target, vf_target, s))

        def q_loss_fn(w):
            q = call(self.qf, w, data.obs, data.actions)  # [(E,) 1 or 2, B]
            loss = 0.5 * (q - q_hat.unsqueeze(-2)).pow(2).mean(-1).sum(-1)
            return loss.sum(), (loss, q)

        grads, (q_loss, q) = grad_and_aux(q_loss_fn, qf)
        adam_(qf, grads, opts["q_optimizer"])

        polyak_(vf_target, vf, cfg.tau)
        stats.update(
            {
                "loss/policy": policy_loss,
                "loss/v": v_loss,
                "loss/q": q_loss,
                "kl_reward": kl_reward.mean(-1),
                "support/replay": ind.mean(-1),
                "q_mean": q.mean((-2, -1)),
                "log_ratio": logit_pi.mean(-1),
                "policy/log_std": log_std_pi.mean((-2, -1)),
            }
        )
        if kl_w is not None:
            stats["kl_weight"] = kl_w.expand(ind.shape[:-1])
        return stats


class DACPlus(DAC):
    """DAC+ (`dac_plus`): this update with DACPlusConfig's defaults (exact log pi in Eq. 13, D_E in half of each
    batch, 10-step Q targets; docs/algorithm.md, "DAC+: which one to use"). No code of its own: every switch is
    DACConfig's, so `dac` with the same `--set` values is the same run."""

    name = "dac_plus"
    config_cls = DACPlusConfig
