"""GAIL, POfD, POfD+BC and DDPGfD (docs/baselines.md): losses against independently computed equations,
the occupancy discriminator on known distributions, the prioritised replay, n-step returns, and runs with
checkpoint round trips through the in-process trainer."""

from __future__ import annotations

import copy
import math
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from torch.nn import functional as F

from dac_ros.algos.common.networks import TanhGaussianPolicy
from dac_ros.algos.common.prioritized import PrioritizedBatch, PrioritizedReplay, SumTree
from dac_ros.algos.ddpgfd import DDPGfD, NStepBuilder, StepRecord, demonstration_records
from dac_ros.algos.gail import GAIL
from dac_ros.algos.onpolicy import Rollout, compute_gae, ppo_policy_loss
from dac_ros.algos.pofd import POfD, POfDBC, bc_loss, pofd_reward
from dac_ros.algos.trpo import conjugate_gradient, flat_grad, gaussian_kl, surrogate_objective, trpo_step
from dac_ros.config import DDPGfDConfig, GAILConfig, POfDBCConfig, POfDConfig, RunConfig, config_for
from dac_ros.envs import EnvSpec
from dac_ros.types import Demonstrations, Transition

TASK = "InvertedPendulum-v5"
LOW, HIGH = np.array([-2.0], dtype=np.float32), np.array([2.0], dtype=np.float32)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def transition(seq, episode, step, obs, action, reward, next_obs, terminated=False, truncated=False, version=1):
    return Transition(
        seq,
        "a0",
        episode,
        step,
        version,
        TASK,
        np.asarray(obs, dtype=np.float32),
        np.asarray(action, dtype=np.float32),
        float(reward),
        float(reward),
        np.asarray(next_obs, dtype=np.float32),
        terminated,
        truncated,
    )


def random_demos(obs_dim=2, act_dim=1, n_traj=3, length=20, seed=0) -> Demonstrations:
    rng = np.random.default_rng(seed)
    ts, seq = [], 0
    for ep in range(n_traj):
        obs = rng.normal(size=obs_dim)
        for k in range(length):
            nxt = rng.normal(size=obs_dim)
            ts.append(
                transition(
                    seq,
                    ep,
                    k,
                    obs,
                    rng.uniform(-1.5, 1.5, act_dim),
                    rng.normal(),
                    nxt,
                    terminated=(k == length - 1 and ep == 0),
                )
            )
            obs, seq = nxt, seq + 1
    return Demonstrations.from_transitions(ts)


# ---- GAE and the rollout -------------------------------------------------------------------------------
def test_gae_matches_discounted_sums_of_td_errors_with_episode_ends():
    gamma, lam = 0.9, 0.8
    rng = np.random.default_rng(1)
    n = 9
    r, v, v_next = rng.normal(size=n), rng.normal(size=n), rng.normal(size=n)
    dones = np.zeros(n)
    dones[2] = 1.0  # terminated at t=2
    cont = np.ones(n)
    cont[[2, 5, 8]] = 0.0  # t=2 terminal, t=5 truncated (bootstraps), t=8 end of the rollout
    # Independent: A_t = sum_k (gamma lam)^k delta_{t+k} over the rows of t's segment.
    delta = r + gamma * (1 - dones) * v_next - v
    segments = [(0, 3), (3, 6), (6, 9)]
    expected = np.zeros(n)
    for lo, hi in segments:
        for t in range(lo, hi):
            expected[t] = sum((gamma * lam) ** (k - t) * delta[k] for k in range(t, hi))
    as_t = lambda x: torch.tensor(x, dtype=torch.float64)  # noqa: E731
    adv, ret = compute_gae(as_t(r), as_t(v), as_t(v_next), as_t(dones), as_t(cont), gamma, lam)
    np.testing.assert_allclose(adv.numpy(), expected, rtol=1e-12)
    np.testing.assert_allclose(ret.numpy(), expected + v, rtol=1e-12)


def tiny_onpolicy(cls=GAIL, cfg_cls=GAILConfig, **overrides):
    base = dict(hidden=(8, 8), disc_hidden=(8, 8), rollout_steps=8, batch_size=4, disc_batch_size=4, device="cpu")
    base.update(overrides)
    return cls(EnvSpec(2, 1, LOW, HIGH), cfg_cls(**base), seed=0)


def test_rollout_chains_only_consecutive_steps_of_one_episode_and_drops_foreign_versions():
    algo = tiny_onpolicy()
    algo.set_demonstrations(random_demos())
    o = np.zeros(2)
    algo.observe(transition(0, 0, 0, o, [0.0], 1, o, version=0))  # warm-up: not from pi, dropped
    script = [
        (0, 0, False, False),
        (0, 1, True, False),  # episode 0 terminates at its step 1
        (1, 0, False, False),
        (1, 1, False, True),  # episode 1 is truncated at its step 1
        (2, 0, False, False),
        (2, 2, False, False),  # a gap (step 1 lost)
        (3, 0, False, False),
    ]
    for k, (ep, st, term, trunc) in enumerate(script):
        algo.observe(transition(k, ep, st, o + k, [0.1], 1.0, o + k + 1, term, trunc))
    data = algo.rollout()
    np.testing.assert_array_equal(data.continues.numpy(), [1, 0, 1, 0, 0, 0, 0])
    np.testing.assert_array_equal(data.dones.numpy(), [0, 1, 0, 0, 0, 0, 0])
    assert algo.updates_due(8) == 0
    algo.observe(transition(9, 3, 1, o, [0.1], 1.0, o, version=2))  # a newer policy acts: old rollout is stale
    assert len(algo.replay) == 1 and algo.rollout_version == 2
    algo.observe(transition(10, 3, 2, o, [0.1], 1.0, o, version=1))  # late transition of the old policy
    assert len(algo.replay) == 1 and algo.dropped == 1 + 7 + 1


# ---- policy objectives -----------------------------------------------------------------------------------
def test_ppo_clipped_surrogate_matches_numpy():
    rng = np.random.default_rng(2)
    logp, logp_old, adv = rng.normal(size=50) * 0.3, rng.normal(size=50) * 0.3, rng.normal(size=50)
    ratio = np.exp(logp - logp_old)
    expected = np.mean(np.maximum(-adv * ratio, -adv * np.clip(ratio, 0.8, 1.2)))
    loss, r = ppo_policy_loss(torch.tensor(logp), torch.tensor(logp_old), torch.tensor(adv), 0.2)
    assert loss.item() == pytest.approx(expected, rel=1e-12)
    assert surrogate_objective(torch.tensor(logp), torch.tensor(logp_old), torch.tensor(adv)).item() == pytest.approx(
        np.mean(ratio * adv), rel=1e-12
    )


def test_gaussian_kl_matches_closed_form_and_monte_carlo_of_the_squashed_policy():
    torch.manual_seed(0)
    m0, m1 = torch.tensor([[0.3, -0.2]]), torch.tensor([[0.1, 0.4]])
    s0, s1 = torch.tensor([[0.5, 1.2]]), torch.tensor([[0.8, 0.9]])
    kl = gaussian_kl(m0, s0.log(), m1, s1.log()).item()
    closed = sum(
        math.log(b / a) + (a * a + (x - y) ** 2) / (2 * b * b) - 0.5
        for a, b, x, y in zip(s0[0].tolist(), s1[0].tolist(), m0[0].tolist(), m1[0].tolist())
    )
    assert kl == pytest.approx(closed, rel=1e-6)
    # tanh is a bijection: the KL of the squashed distributions is the same (Monte Carlo in action space).
    u = m0 + s0 * torch.randn(200_000, 2)
    y = torch.tanh(u)

    def log_density(y, m, s):
        uu = torch.atanh(y.clamp(-1 + 1e-7, 1 - 1e-7))
        return (torch.distributions.Normal(m, s).log_prob(uu) - torch.log(1 - y * y)).sum(-1)

    mc = (log_density(y, m0, s0) - log_density(y, m1, s1)).mean().item()
    assert mc == pytest.approx(closed, abs=0.02)


def test_trpo_conjugate_gradient_solves_the_fisher_system_and_the_step_fits_the_trust_region():
    torch.manual_seed(3)
    policy = TanhGaussianPolicy(2, 1, (4,), LOW, HIGH).double()  # linear policy: 6 parameters
    params = list(policy.parameters())
    obs = torch.randn(256, 2, dtype=torch.float64)
    with torch.no_grad():
        actions, _ = policy(obs)
        logp_old = policy.log_prob(obs, actions)
        mean_old, log_std_old = policy._dist_params(obs)
    adv = torch.randn(256, dtype=torch.float64) + actions[:, 0]  # prefer larger actions

    def objective():
        return surrogate_objective(policy.log_prob(obs, actions), logp_old, adv)

    def kl():
        mean, log_std = policy._dist_params(obs)
        return gaussian_kl(mean_old, log_std_old, mean, log_std)

    # The Fisher matrix as the explicit Hessian of the KL at theta_old, independent of the CG code.
    theta0 = torch.cat([p.detach().reshape(-1) for p in params])
    shapes = [p.shape for p in params]

    def kl_of(theta):
        chunks, off = [], 0
        for s in shapes:
            n = math.prod(s)
            chunks.append(theta[off : off + n].reshape(s))
            off += n
        state = dict(zip([k for k, _ in policy.named_parameters()], chunks))
        mean, log_std = _dist_with(state, obs)
        return gaussian_kl(mean_old, log_std_old, mean, log_std)

    fisher = torch.autograd.functional.hessian(kl_of, theta0)
    g = flat_grad(objective(), params)
    damping = 0.1
    kl_grad = flat_grad(kl(), params, create_graph=True)
    x = conjugate_gradient(lambda v: flat_grad(kl_grad @ v, params, retain_graph=True) + damping * v, g, 6)
    x_direct = torch.linalg.solve(fisher + damping * torch.eye(6, dtype=torch.float64), g)
    np.testing.assert_allclose(x.detach().numpy(), x_direct.numpy(), rtol=1e-6, atol=1e-9)

    with torch.no_grad():
        before = objective()
    stats = trpo_step(params, objective, kl, max_kl=0.01, cg_iters=10, damping=0.0, line_search_steps=10)
    with torch.no_grad():
        after, kl_after = objective(), kl()
        step = torch.cat([p.reshape(-1) for p in params]) - theta0
    assert stats["trpo/accepted"].item() == 1.0
    assert 0 < kl_after.item() <= 0.015 and after.item() > before.item()
    # 0.5 s' F s = delta for the full step s; the taken step is a fraction f of it.
    frac = stats["trpo/step_fraction"].item()
    assert 0.5 * (step @ fisher @ step).item() == pytest.approx(0.01 * frac**2, rel=1e-3)


def _dist_with(state: dict, obs: torch.Tensor):
    """The policy's (mean, log_std) with parameters from `state` (linear policy: trunk is Identity)."""
    out = F.linear(obs, state["head.weight"], state["head.bias"])
    mean, log_std = out.chunk(2, dim=-1)
    return mean, log_std.clamp(-20.0, 2.0)


# ---- the occupancy discriminator -----------------------------------------------------------------------
def test_discriminator_step_loss_is_the_bce_of_policy_1_expert_0():
    algo = tiny_onpolicy()
    torch.manual_seed(4)
    po, pa, eo, ea = torch.randn(16, 2), torch.randn(16, 1), torch.randn(16, 2) + 1, torch.randn(16, 1) + 1
    before = copy.deepcopy(algo.discriminator)
    before.obs_norm.update(torch.cat([po, eo]))  # obs_norm: D's statistics take in both batches before the step
    stats = algo.discriminator_step(po, pa, eo, ea)
    with torch.no_grad():
        d_pi = torch.sigmoid(before(po, pa)).numpy().astype(np.float64)
        d_e = torch.sigmoid(before(eo, ea)).numpy().astype(np.float64)
    expected = -np.mean(np.log(d_pi)) - np.mean(np.log(1 - d_e))
    assert stats["loss/discriminator"].item() == pytest.approx(expected, rel=1e-5)
    assert not torch.equal(before.net[0].weight, algo.discriminator.net[0].weight)


def test_discriminator_separates_two_gaussians_and_its_logit_is_the_log_density_ratio():
    """Expert (s, a) ~ N(+1.5, I), policy (s, a) ~ N(-1.5, I): the optimal logit log rho_pi/rho_E is
    -3 (s + a); the Bayes accuracy is Phi(2.12) = 0.983."""
    torch.manual_seed(5)
    algo = GAIL(EnvSpec(1, 1, LOW * 10, HIGH * 10), GAILConfig(disc_hidden=(32, 32), lr=3e-3, device="cpu"), seed=0)
    for _ in range(300):
        p = torch.randn(128, 2) - 1.5
        e = torch.randn(128, 2) + 1.5
        algo.discriminator_step(p[:, :1], p[:, 1:], e[:, :1], e[:, 1:])
    p, e = torch.randn(4000, 2) - 1.5, torch.randn(4000, 2) + 1.5
    with torch.no_grad():
        lp, le = algo.discriminator(p[:, :1], p[:, 1:]), algo.discriminator(e[:, :1], e[:, 1:])
    accuracy = 0.5 * ((lp > 0).float().mean() + (le < 0).float().mean()).item()
    assert accuracy > 0.95
    x = torch.cat([p, e])
    logit = torch.cat([lp, le])
    true = -3.0 * x.sum(1)
    central = true.abs() < 4  # where both densities have mass
    assert (logit[central] - true[central]).abs().mean().item() < 0.4
    assert np.corrcoef(logit.numpy(), true.numpy())[0, 1] > 0.99
    # GAIL's reward -log D = softplus(-logit) is larger on expert pairs.
    r_e = algo.discriminator_reward(e[:, :1], e[:, 1:]).mean().item()
    assert r_e > algo.discriminator_reward(p[:, :1], p[:, 1:]).mean().item() + 2.0
    assert r_e == pytest.approx(-torch.log(torch.sigmoid(le)).mean().item(), rel=1e-4)


# ---- GAIL / POfD / POfD+BC iterations -----------------------------------------------------------------
def hand_rollout(n=8, seed=6) -> Rollout:
    g = torch.Generator().manual_seed(seed)
    obs, next_obs = torch.randn(n, 2, generator=g), torch.randn(n, 2, generator=g)
    actions = torch.rand(n, 1, generator=g) * 3.8 - 1.9
    rewards = torch.randn(n, generator=g)
    dones = torch.zeros(n)
    dones[3] = 1
    continues = torch.ones(n)
    continues[[3, n - 1]] = 0
    return Rollout(obs, actions, rewards, next_obs, dones, continues)


def test_pofd_reshaped_reward_and_decaying_lambda1():
    logit, r = torch.tensor([-2.0, 0.0, 3.0]), torch.tensor([1.0, 0.0, -1.0])
    expected = r.numpy() - 0.5 * np.log(1 / (1 + np.exp(-logit.numpy())))
    np.testing.assert_allclose(pofd_reward(r, logit, 0.5).numpy(), expected, rtol=1e-6)
    algo = tiny_onpolicy(POfD, POfDConfig, lambda1=0.4, lambda1_decay=0.5, lambda1_min=0.06)
    algo.set_demonstrations(random_demos())
    data = hand_rollout()
    for k, lam in enumerate([0.4, 0.2, 0.1, 0.06, 0.06]):
        stats = algo.update(data)
        assert stats["pofd/lambda1"].item() == pytest.approx(lam)
        # The reward was reshaped with D_{w_{i+1}} (the discriminator after this iteration's step, which the
        # policy step does not change): recompute it from the discriminator now.
        with torch.no_grad():
            d = torch.sigmoid(algo.discriminator(data.obs, data.actions)).numpy()
        shaped = data.rewards.numpy() - lam * np.log(d)
        assert stats["reward/learner_mean"].item() == pytest.approx(shaped.mean(), rel=1e-5), k


def test_value_targets_are_standardised_by_running_stats_and_gae_uses_de_standardised_values():
    algo = tiny_onpolicy(POfD, POfDConfig, lambda1=0.0, value_norm=True)
    algo.set_demonstrations(random_demos())
    data = hand_rollout()
    seen = []
    for scale in (-300.0, -900.0):  # returns far from V's initial scale, as on Pendulum-v1
        rollout = data._replace(rewards=data.rewards + scale)
        mean, std = algo.value_mean_std()
        probe = copy.deepcopy(algo)
        probe.track_observations(rollout.obs)  # obs_norm: the iteration's V sees the statistics with this rollout
        with torch.no_grad():
            values = probe.vf(rollout.obs) * std + mean
            next_values = probe.vf(rollout.next_obs) * std + mean
            _, returns = compute_gae(
                rollout.rewards,
                values,
                next_values,
                rollout.dones,
                rollout.continues,
                algo.cfg.gamma,
                algo.cfg.gae_lambda,
            )
        seen.append(returns.double())
        algo.update(rollout)
        everything = torch.cat(seen)
        got_mean, got_std = algo.value_mean_std()
        assert got_mean == pytest.approx(everything.mean().item(), rel=1e-9)
        assert got_std == pytest.approx(everything.std(unbiased=False).item(), rel=1e-9)
    # V's output is in standardised units: values_of maps it back to returns.
    with torch.no_grad():
        np.testing.assert_allclose(
            algo.values_of(data.obs).numpy(), (algo.vf(data.obs) * got_std + got_mean).numpy(), rtol=1e-6
        )
    off = tiny_onpolicy(POfD, POfDConfig, lambda1=0.0, value_norm=False)
    off.set_demonstrations(random_demos())
    off.update(data._replace(rewards=data.rewards - 300.0))
    assert off.value_mean_std() == (0.0, 1.0)


def test_gail_ignores_the_environment_reward():
    algo = tiny_onpolicy()
    algo.set_demonstrations(random_demos())
    data = hand_rollout()
    stats = algo.update(data._replace(rewards=data.rewards * 1000))
    with torch.no_grad():
        expected = -torch.log(torch.sigmoid(algo.discriminator(data.obs, data.actions))).mean().item()
    assert stats["reward/learner_mean"].item() == pytest.approx(expected, rel=1e-5)


def test_bc_term_is_the_tanh_gaussian_negative_log_likelihood():
    torch.manual_seed(7)
    policy = TanhGaussianPolicy(2, 1, (8, 8), LOW, HIGH)
    obs, act = torch.randn(32, 2), torch.rand(32, 1) * 3.8 - 1.9
    with torch.no_grad():
        mean, log_std = policy._dist_params(obs)
    m, s = mean.numpy().astype(np.float64), np.exp(log_std.numpy().astype(np.float64))
    y = act.numpy().astype(np.float64) / 2.0  # scale 2, bias 0
    u = np.arctanh(y)
    log_pi = (-0.5 * ((u - m) / s) ** 2 - np.log(s) - 0.5 * np.log(2 * np.pi) - np.log(2.0 * (1 - y * y))).sum(-1)
    assert bc_loss(policy, obs, act).item() == pytest.approx(-log_pi.mean(), rel=1e-4)


@pytest.mark.parametrize("optimizer", ["trpo", "ppo"])
def test_pofd_bc_adds_the_weighted_bc_loss_and_cloning_moves_the_policy_to_the_demonstration(optimizer):
    demos = random_demos(n_traj=1, length=1)  # one expert pair: every BC sample is that pair
    algo = tiny_onpolicy(POfDBC, POfDBCConfig, bc_weight=3.0, bc_batch_size=16, policy_optimizer=optimizer, max_kl=0.05)
    algo.set_demonstrations(demos)
    s_e, a_e = torch.as_tensor(demos.obs), torch.as_tensor(demos.actions)
    data = hand_rollout()
    data = data._replace(rewards=torch.zeros_like(data.rewards))  # no RL signal beyond the discriminator
    with torch.no_grad():
        nll_before = -algo.policy.log_prob(s_e, a_e).item()
    for _ in range(5):
        stats = algo.update(data)
    with torch.no_grad():
        nll_after = -algo.policy.log_prob(s_e, a_e).item()
    if optimizer == "trpo":  # loss/aux is evaluated after the step on the iteration's BC sample
        assert stats["loss/aux"].item() == pytest.approx(3.0 * nll_after, rel=1e-4)
    assert nll_after < nll_before - 0.1
    plain = tiny_onpolicy(POfD, POfDConfig)
    assert plain.aux_batch(None) is None  # POfD: no BC term


# ---- DDPGfD -----------------------------------------------------------------------------------------------
def tiny_ddpgfd(**overrides) -> DDPGfD:
    base = dict(
        hidden=(8, 8),
        batch_size=4,
        replay_size=16,
        n_step=3,
        gamma=0.9,
        device="cpu",
        critic_l2=0.01,
        actor_l2=0.02,
        n_step_loss_weight=0.7,
    )
    base.update(overrides)
    return DDPGfD(EnvSpec(2, 1, LOW, HIGH), DDPGfDConfig(**base), seed=0)


def test_ddpgfd_losses_are_weighted_1_step_and_n_step_td_plus_l2():
    algo = tiny_ddpgfd()
    algo.set_demonstrations(random_demos(n_traj=1, length=6))
    g = torch.Generator().manual_seed(8)
    b = 4
    batch = PrioritizedBatch(
        torch.randn(b, 2, generator=g),
        torch.rand(b, 1, generator=g) * 3 - 1.5,
        torch.randn(b, generator=g),
        torch.randn(b, 2, generator=g),
        torch.tensor([0.0, 1.0, 0.0, 0.0]),
        torch.randn(b, generator=g),
        torch.randn(b, 2, generator=g),
        torch.tensor([0.0, 1.0, 1.0, 0.0]),
        torch.tensor([0.729, 0.81, 0.9, 0.729]),
        torch.tensor([1.0, 0.5, 0.25, 0.8]),
        torch.tensor([0, 1, 6, 7]),
        torch.tensor([1.0, 1.0, 0.0, 0.0]),
    )
    before = copy.deepcopy(algo)
    stats = algo.update(batch)
    with torch.no_grad():
        q_t = lambda s: before.qf_target(s, before.policy_target(s)[0])[0].numpy()  # noqa: E731
        y1 = batch.rewards.numpy() + 0.9 * (1 - batch.dones.numpy()) * q_t(batch.next_obs)
        yn = batch.n_rewards.numpy() + batch.n_discounts.numpy() * (1 - batch.n_dones.numpy()) * q_t(batch.n_next_obs)
        q = before.qf(batch.obs, batch.actions)[0].numpy()
        w = batch.weights.numpy()
        l2_q = sum((p.numpy() ** 2).sum() for n, p in before.qf.named_parameters() if n.endswith("weight"))
        l2_pi = sum((p.numpy() ** 2).sum() for n, p in before.policy.named_parameters() if n.endswith("weight"))
        loss_1, loss_n = np.mean(w * (y1 - q) ** 2), np.mean(w * (yn - q) ** 2)
        # the actor step uses the critic after its own step
        q_pi = algo.qf(batch.obs, before.policy(batch.obs)[0])[0].numpy()
    assert stats["loss/q_1step"].item() == pytest.approx(loss_1, rel=1e-5)
    assert stats["loss/q_nstep"].item() == pytest.approx(loss_n, rel=1e-5)
    assert stats["loss/q"].item() == pytest.approx(loss_1 + 0.7 * loss_n + 0.01 * l2_q, rel=1e-5)
    assert stats["loss/policy"].item() == pytest.approx(-q_pi.mean() + 0.02 * l2_pi, rel=1e-5, abs=1e-6)
    # priorities from the 1-step TD errors, with the demonstration bonus on indices 0 and 1
    cfg = algo.cfg
    p = np.abs(y1 - q) + cfg.per_eps + cfg.per_eps_demo * np.array([1, 1, 0, 0])
    np.testing.assert_allclose(algo.replay.tree.leaves[[0, 1, 6, 7]], p**cfg.per_alpha, rtol=1e-5)


def rec(ep, step, r, term=False, trunc=False, obs=None):
    o = np.full(1, 10 * ep + step, dtype=np.float32) if obs is None else obs
    return StepRecord(o, np.zeros(1, np.float32), float(r), o + 0.5, term, trunc, ep, step)


def test_n_step_returns_on_a_scripted_stream_with_termination_truncation_and_gaps():
    g = 0.5
    b = NStepBuilder(3, g)
    rows = []
    for k in range(5):  # episode 0: r = 1..5, terminates at step 4
        rows += b.push(rec(0, k, k + 1, term=(k == 4)))
    for k in range(2):  # episode 1: r = 10, 20, truncated at step 1
        rows += b.push(rec(1, k, 10 * (k + 1), trunc=(k == 1)))
    rows += b.push(rec(2, 0, 7.0))
    rows += b.push(rec(2, 2, 8.0))  # step 1 lost: window of (2, 0) is cut, bootstrapped from its next_obs
    assert len(rows) == 8 and len(b.pending) == 1
    start = [(r[0][0]) for r in rows]
    assert start == [0, 1, 2, 3, 4, 10, 11, 20]
    n_ret = [r[5] for r in rows]
    expected = [1 + g * 2 + g * g * 3, 2 + g * 3 + g * g * 4, 3 + g * 4 + g * g * 5, 4 + g * 5, 5, 10 + g * 20, 20, 7]
    np.testing.assert_allclose(n_ret, expected)
    np.testing.assert_allclose([r[8] for r in rows], [g**3, g**3, g**3, g**2, g, g**2, g, g])
    assert [r[7] for r in rows] == [0, 0, 1, 1, 1, 0, 0, 0]  # terminal inside the window: no bootstrap
    np.testing.assert_allclose([r[6][0] for r in rows], [2.5, 3.5, 4.5, 4.5, 4.5, 11.5, 11.5, 20.5])
    assert [r[4] for r in rows] == [0, 0, 0, 0, 1, 0, 0, 0]  # 1-step done only for the terminal step


def test_ddpgfd_observe_builds_n_step_rows_and_demonstrations_are_segmented():
    algo = tiny_ddpgfd(n_step=2, gamma=0.5, replay_size=64)
    demos = random_demos(n_traj=2, length=3)  # trajectory 0 ends terminal, trajectory 1 not (bootstrapped)
    records = demonstration_records(demos)
    assert [(r.episode_id, r.step) for r in records] == [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2)]
    algo.set_demonstrations(demos)
    assert algo.replay.n_demo == 6
    r = demos.rewards
    np.testing.assert_allclose(
        algo.replay.n_rewards[:6].numpy(),
        [r[0] + 0.5 * r[1], r[1] + 0.5 * r[2], r[2], r[3] + 0.5 * r[4], r[4] + 0.5 * r[5], r[5]],
        rtol=1e-6,
    )
    np.testing.assert_array_equal(algo.replay.n_dones[:6].numpy(), [0, 1, 1, 0, 0, 0])
    for k in range(4):
        algo.observe(transition(k, 0, k, [k, 0], [0.0], 1.0, [k + 1, 0], terminated=(k == 3)))
    assert len(algo.replay) == 6 + 4
    np.testing.assert_allclose(algo.replay.n_rewards[6:10].numpy(), [1.5, 1.5, 1.5, 1.0])
    np.testing.assert_allclose(algo.replay.n_discounts[6:10].numpy(), [0.25, 0.25, 0.25, 0.5])


# ---- prioritised replay ----------------------------------------------------------------------------------
def test_sum_tree_prefix_sums_and_search_match_cumsum():
    rng = np.random.default_rng(9)
    tree = SumTree(37)
    leaves = rng.uniform(0.1, 2.0, 37)
    tree.update(np.arange(37), leaves)
    tree.update(np.array([5, 5, 11]), np.array([9.0, 3.0, 0.5]))  # a repeated index keeps its last value
    leaves[5], leaves[11] = 3.0, 0.5
    assert tree.total() == pytest.approx(leaves.sum()) and tree.min() == pytest.approx(leaves.min())
    cums = np.concatenate([[0], np.cumsum(leaves)])
    for n in (0, 1, 13, 32, 37):
        assert tree.prefix_sum(n) == pytest.approx(cums[n])
    mass = rng.uniform(0, leaves.sum(), 1000)
    np.testing.assert_array_equal(tree.find(mass), np.searchsorted(cums, mass, side="right") - 1)
    rebuilt = SumTree(37)
    rebuilt.rebuild(leaves)
    np.testing.assert_allclose(rebuilt.sums, tree.sums)
    np.testing.assert_allclose(rebuilt.mins, tree.mins)


def row(v: float) -> tuple:
    o = np.full(2, v, dtype=np.float32)
    return (o, np.full(1, v, np.float32), v, o + 1, 0.0, v, o + 2, 0.0, 0.9)


def test_demonstrations_are_never_evicted_when_the_agent_ring_wraps():
    buf = PrioritizedReplay(2, 1, capacity=7, alpha=0.6)
    buf.set_demonstrations([row(-1.0), row(-2.0), row(-3.0)])
    for k in range(100):
        buf.add(*row(float(k)))
    assert len(buf) == 10 and buf.n_demo == 3
    np.testing.assert_array_equal(buf.rewards[:3].numpy(), [-1, -2, -3])
    assert sorted(buf.rewards[3:].tolist()) == list(range(93, 100))
    assert buf.tree.leaves[:10].min() > 0 and buf.tree.total() == pytest.approx(buf.tree.leaves[:10].sum())
    with pytest.raises(RuntimeError):
        buf.set_demonstrations([row(0.0)])


def test_priorities_from_td_errors_set_sampling_frequencies_proportional_to_p_alpha():
    alpha, eps, eps_d = 0.7, 0.01, 0.5
    buf = PrioritizedReplay(2, 1, capacity=8, alpha=alpha, eps=eps, eps_demo=eps_d)
    buf.set_demonstrations([row(-1.0), row(-2.0)])
    for k in range(8):
        buf.add(*row(float(k)))
    g = torch.Generator().manual_seed(10)
    first = buf.sample(10, g, beta=0.5)
    td = np.array([0.0, 0.3, 1.0, 2.0, 0.1, 4.0, 0.0, 0.5, 1.5, 3.0])
    buf.update_priorities(torch.arange(10), torch.tensor(td))
    p = np.abs(td) + eps + eps_d * (np.arange(10) < 2)  # the demonstration bonus on rows 0, 1
    np.testing.assert_allclose(buf.tree.leaves[:10], p**alpha, rtol=1e-12)
    assert buf.tree.total() == pytest.approx((p**alpha).sum())
    assert buf.max_priority == pytest.approx(max(1.0, p.max()))
    assert first.indices.shape == (10,)
    counts = np.zeros(10)
    for _ in range(400):
        counts += np.bincount(buf.sample_indices(250, g), minlength=10)
    freq, target = counts / counts.sum(), p**alpha / (p**alpha).sum()
    np.testing.assert_allclose(freq, target, atol=0.004)
    chi2 = ((counts - target * counts.sum()) ** 2 / (target * counts.sum())).sum()
    assert chi2 < 27.9  # chi-square, 9 dof, p = 0.001
    batch = buf.sample(64, g, beta=0.5)
    idx = batch.indices.numpy()
    prob = (p**alpha / (p**alpha).sum())[idx]
    w = (10 * prob) ** -0.5 / (10 * (p**alpha).min() / (p**alpha).sum()) ** -0.5
    np.testing.assert_allclose(batch.weights.numpy(), w, rtol=1e-5)
    np.testing.assert_array_equal(batch.is_demo.numpy(), (idx < 2).astype(np.float32))
    demo_idx = buf.sample_indices(500, g, demo_only=True)
    assert set(demo_idx.tolist()) <= {0, 1}
    assert abs((demo_idx == 0).mean() - (p[0] ** alpha) / (p[:2] ** alpha).sum()) < 0.05


def test_prioritized_replay_state_round_trip():
    buf = PrioritizedReplay(2, 1, capacity=5)
    buf.set_demonstrations([row(-1.0)])
    for k in range(8):
        buf.add(*row(float(k)))
    buf.update_priorities(np.array([0, 3]), np.array([2.0, 0.2]))
    state = buf.state_dict()
    other = PrioritizedReplay(2, 1, capacity=5)
    other.load_state_dict(state)
    assert (other.pos, other.size, other.n_demo, other.max_priority) == (buf.pos, buf.size, 1, buf.max_priority)
    np.testing.assert_allclose(other.tree.sums, buf.tree.sums)
    for f in PrioritizedReplay.FIELDS:
        assert torch.equal(getattr(other, f), getattr(buf, f))


MEMORY_PROBE = """
import os, sys, numpy as np, torch
from dac_ros.algos.common.prioritized import PrioritizedReplay
from dac_ros.algos.common.replay import ReplayBuffer, ScoredReplay
def rss():
    return int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
kind, base = sys.argv[1], rss()
replay = {"uniform": ReplayBuffer, "scored": ScoredReplay, "prioritized": PrioritizedReplay}[kind](348, 17, 1_000_000)
built = rss() - base
o, a = np.ones(348, np.float32), np.ones(17, np.float32)
for i in range(2000):
    replay.add(o * i, a, float(i), o, False, *((0.0, o, False, 0.99) if kind == "prioritized" else ()))
g = torch.Generator().manual_seed(0)
idx = replay.sample_indices(256, g)
obs = replay.obs[torch.as_tensor(idx)]
assert bool((obs[:, 0] == torch.as_tensor(idx, dtype=torch.float32)).all()), "a sampled row is not the row written"
print(built, rss() - base)
"""


@pytest.mark.skipif(not os.path.exists("/proc/self/statm"), reason="reads the resident set size from Linux /proc")
@pytest.mark.parametrize("kind", ["uniform", "scored", "prioritized"])
def test_a_replay_holds_memory_only_for_the_rows_written(kind):
    """A 1M-row replay of Humanoid-v5's dimensions (2.7 GB of storage, 4.1 GB prioritised) costs resident memory
    only as rows are written (torch.empty), and every sampled row is one that was written. In a fresh process,
    so that the resident set size measures this replay alone."""
    done = subprocess.run([sys.executable, "-c", MEMORY_PROBE, kind], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    built, filled = (int(x) for x in done.stdout.split())
    assert built < 64 * 2**20, f"{kind}: {built / 2**20:.0f} MiB resident right after construction"
    assert filled < 128 * 2**20, f"{kind}: {filled / 2**20:.0f} MiB resident after 2,000 rows"


# ---- through the in-process trainer, with checkpoint round trips ----------------------------------------
TINY = {
    "gail": dict(hidden=(16, 16), disc_hidden=(16, 16), rollout_steps=100, batch_size=50, disc_batch_size=50),
    "pofd": dict(
        hidden=(16, 16),
        disc_hidden=(16, 16),
        rollout_steps=100,
        batch_size=50,
        disc_batch_size=50,
        policy_optimizer="ppo",
        ppo_epochs=2,
    ),
    "pofd_bc": dict(
        hidden=(16, 16), disc_hidden=(16, 16), rollout_steps=100, batch_size=50, disc_batch_size=50, bc_batch_size=50
    ),
    "ddpgfd": dict(hidden=(16, 16), batch_size=32, replay_size=200, n_step=3, pretrain_updates=20),
}


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory):
    from dac_ros.envs import make_env
    from dac_ros.run.demos import save_npz

    env = make_env(TASK, 1)
    rng = np.random.default_rng(11)
    ts = []
    for ep in range(3):
        obs, _ = env.reset(seed=ep)
        done, k = False, 0
        while not done:
            a = rng.uniform(-0.3, 0.3, 1).astype(np.float32)
            nxt, r, term, trunc, info = env.step(a)
            ts.append(transition(len(ts), ep, k, obs, a, r, nxt, term, trunc))
            obs, k, done = nxt, k + 1, term or trunc
    path = tmp_path_factory.mktemp("demos") / "demos.npz"
    save_npz(path, Demonstrations.from_transitions(ts))
    return str(path)


@pytest.mark.parametrize("algorithm", sorted(TINY))
def test_runs_through_the_trainer_and_checkpoints_round_trip(algorithm, demo_file, tmp_path):
    from dac_ros.run.trainer import InProcessTrainer

    ckpt = str(tmp_path / "ckpt")

    def run(steps):
        return RunConfig(
            task=TASK,
            algorithm=algorithm,
            seed=0,
            total_steps=steps,
            reward_delay=1,
            eval_interval=0,
            eval_episodes=1,
            demos=demo_file,
            checkpoint_dir=ckpt,
            checkpoint_interval=10_000,
            algo=dict(TINY[algorithm], device="cpu"),
        )

    steps, more = (120, 200) if algorithm == "ddpgfd" else (250, 420)  # on-policy: 2.5 rollouts, then 4.2
    first = InProcessTrainer(run(steps))
    first.train()
    if algorithm == "ddpgfd":
        assert first.core.update_steps == steps and first.core.algo.pretrain_steps == 20
        assert first.core.algo.replay.n_demo == first.core.demo_size
    else:
        assert first.core.update_steps == 2 and len(first.core.algo.replay) == 50  # mid-rollout checkpoint
    assert first.core.policy_version == first.core.update_steps + 1
    second = InProcessTrainer(run(more))
    assert second.loop.env_step == steps
    a, b = first.core.algo, second.core.algo
    for name, module in a.modules().items():
        for (k, v), (k2, v2) in zip(module.state_dict().items(), b.modules()[name].state_dict().items()):
            assert k == k2 and torch.equal(v, v2), f"{name}.{k}"
    for f in a.replay.FIELDS:
        assert torch.equal(getattr(a.replay, f)[: len(a.replay)], getattr(b.replay, f)[: len(b.replay)])
    assert len(a.replay) == len(b.replay)
    if algorithm == "ddpgfd":
        np.testing.assert_array_equal(a.replay.tree.sums, b.replay.tree.sums)
        assert [r.to_json() for r in a.nstep.pending] == [r.to_json() for r in b.nstep.pending]
    else:
        assert torch.equal(a.rollout_info, b.rollout_info) and a.rollout_version == b.rollout_version
    second.train()
    assert second.loop.env_step == more
    assert second.core.update_steps == (more if algorithm == "ddpgfd" else 4)
    assert second.evaluations[-1].env_step == more


def test_checkpoint_from_before_value_norm_loads_and_a_missing_required_tensor_does_not(tmp_path):
    from safetensors.torch import load_file, save_file

    from dac_ros.run.checkpoint import CheckpointError
    from dac_ros.run.core import TrainingCore

    def core():
        c = TrainingCore(
            EnvSpec(2, 1, LOW, HIGH, TASK),
            "pofd",
            seed=0,
            algo_config=config_for("pofd", TASK, dict(TINY["pofd"], device="cpu")),
        )
        c.set_demonstrations(random_demos())
        return c

    src = core()
    src.algo.value_stats.copy_(torch.tensor([10.0, -3.0, 40.0], dtype=torch.float64))
    src.save(tmp_path / "c")
    tensors = load_file(str(tmp_path / "c" / "tensors.safetensors"))
    del tensors["extra.value_stats"]  # as written by the code before value standardisation
    save_file(tensors, str(tmp_path / "c" / "tensors.safetensors"))
    old = core()
    old.load(tmp_path / "c")
    assert old.algo.value_stats.tolist() == [0.0, 0.0, 0.0]  # starts its statistics afresh
    for name, module in src.algo.modules().items():
        assert all(torch.equal(v, old.algo.modules()[name].state_dict()[k]) for k, v in module.state_dict().items())
    del tensors["extra.rollout_info"]
    save_file(tensors, str(tmp_path / "c" / "tensors.safetensors"))
    with pytest.raises(CheckpointError, match="does not fit"):
        core().load(tmp_path / "c")


def test_configs_follow_appendix_d_and_register():
    assert config_for("gail", "Hopper-v5").rollout_steps == 1000
    assert config_for("pofd", "Humanoid-v5").rollout_steps == 5000
    assert config_for("pofd_bc", "Ant-v5", {"bc_weight": 0.5}).bc_weight == 0.5
    assert config_for("ddpgfd", "Hopper-v5").batch_size == 256
    with pytest.raises(ValueError):
        config_for("gail", "Hopper-v5", {"no_such_field": 1})
