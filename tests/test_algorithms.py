"""DAC (Section 4.2) and SAC: each loss equals its equation evaluated independently here, Theorem 2,
the RND support estimate (Eq. 14-15), the augmented reward's clip, the ablation switches."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch
from torch.nn import functional as F

from dac_ros.algos import DAC, SAC
from dac_ros.algos.common.networks import Discriminator, RNDSupport, discriminator_loss
from dac_ros.algos.common.replay import ScoredReplay
from dac_ros.config import DACConfig, SACConfig
from dac_ros.envs import EnvSpec
from dac_ros.types import Batch, Demonstrations, Transition

OBS, ACT, B = 5, 2, 16


def hand_batch(seed: int, n: int = B) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(
        torch.randn(n, OBS, generator=g),
        torch.rand(n, ACT, generator=g) * 2 - 1,
        torch.randn(n, generator=g),
        torch.randn(n, OBS, generator=g),
        (torch.rand(n, generator=g) < 0.2).float(),
    )


def small_demos(n: int = 64, seed: int = 0) -> Demonstrations:
    rng = np.random.default_rng(seed)
    return Demonstrations(
        rng.normal(size=(n, OBS)).astype(np.float32),
        rng.uniform(-1, 1, (n, ACT)).astype(np.float32),
        rng.normal(size=(n, OBS)).astype(np.float32),
        np.zeros(n, np.float32),
        np.zeros(n, np.float32),
        np.repeat(np.arange(4), n // 4),
    )


def tanh_gaussian_sample(policy, obs, eps):
    """a = f_theta(eps; s) (Eq. 12), written out: tanh(mean + std * eps) scaled to the bounds."""
    h = F.relu(policy.trunk(obs))
    mean, log_std = policy.head(h).chunk(2, dim=-1)
    log_std = log_std.clamp(-20, 2)
    u = mean + log_std.exp() * eps
    normal_logp = (-0.5 * eps**2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
    log_pi = normal_logp - torch.log(policy.action_scale * (1 - torch.tanh(u) ** 2) + 1e-12).sum(-1)
    return torch.tanh(u) * policy.action_scale + policy.action_bias, log_pi


def next_normals(algo, count: int, rows: int = B) -> list[torch.Tensor]:
    """The next `count` standard-normal [rows, ACT] draws of the algorithm's generator (its state untouched),
    i.e. the eps of Eq. 12 its next update will use."""
    g = torch.Generator()
    g.set_state(algo.generator.get_state())
    return [torch.randn(rows, ACT, generator=g) for _ in range(count)]


def make_dac(**kw) -> DAC:
    table1 = {"alpha": 2.0, "mu": 100.0, "M": 1.5, **kw}  # Hopper's row of Table 1
    cfg = DACConfig(
        hidden=(16, 16),
        disc_hidden=(16, 16),
        rnd_hidden=(16, 16),
        batch_size=B,
        warmup_steps=0,
        rnd_epochs=3,
        device="cpu",
        **table1,
    )
    dac = DAC(EnvSpec(OBS, ACT, -np.ones(ACT), np.ones(ACT)), cfg, seed=3)
    dac.set_demonstrations(small_demos())
    return dac


@pytest.mark.parametrize("twin", [True, False])
def test_dac_value_q_policy_losses_equal_equations(twin):
    dac = make_dac(twin_q=twin, disc_updates_per_step=0, alpha=2.0, mu=10.0, M=1.5, gamma=0.97)
    batch = hand_batch(1)
    before = copy.deepcopy(dac)
    (eps,) = next_normals(dac, 1)
    stats = dac.update(batch)

    cfg = dac.cfg
    with torch.no_grad():
        ind = torch.exp(-cfg.mu * before.support.prediction_error(batch.obs))  # Eq. 15
        a_pi, _ = tanh_gaussian_sample(before.policy, batch.obs, eps)
        logit = before.discriminator(batch.obs, a_pi)  # log D/(1-D)
        q_pi = before.qf(batch.obs, a_pi).min(0).values
        # Eq. 13
        expected_policy = (ind * logit - q_pi).mean()
        # Eq. 9, augmented reward clipped to (0, M)
        kl_reward = ind * torch.clamp(cfg.M - logit, 0.0, cfg.M)
        expected_v = (0.5 * (before.vf(batch.obs) - (q_pi + kl_reward)) ** 2).mean()
        # Eq. 10 (one term per Q network, each 1/2 squared residual)
        q_hat = cfg.alpha * batch.rewards + cfg.gamma * (1 - batch.dones) * before.vf_target(batch.next_obs)
        q = before.qf(batch.obs, batch.actions)
        expected_q = sum((0.5 * (q[i] - q_hat) ** 2).mean() for i in range(q.shape[0]))
    assert torch.allclose(stats["loss/policy"], expected_policy, atol=1e-5)
    assert torch.allclose(stats["loss/v"], expected_v, atol=1e-5)
    assert torch.allclose(stats["loss/q"], expected_q, atol=1e-5)
    assert torch.allclose(stats["kl_reward"], kl_reward.mean(), atol=1e-6)
    # and the update moved every trained network
    for name in ("policy", "qf", "vf"):
        moved = any(
            not torch.equal(p, q) for p, q in zip(getattr(dac, name).parameters(), getattr(before, name).parameters())
        )
        assert moved, name


def test_dac_ablations_remove_their_term():
    batch = hand_batch(2)
    for flags in ({"use_kl_reward": False}, {"use_kl_policy_loss": False}):
        dac = make_dac(disc_updates_per_step=0, **flags)
        before = copy.deepcopy(dac)
        (eps,) = next_normals(dac, 1)
        stats = dac.update(batch)
        with torch.no_grad():
            a_pi, _ = tanh_gaussian_sample(before.policy, batch.obs, eps)
            q_pi = before.qf(batch.obs, a_pi).min(0).values
            if "use_kl_reward" in flags:  # V target without the KL augmented reward
                expected = (0.5 * (before.vf(batch.obs) - q_pi) ** 2).mean()
                assert torch.allclose(stats["loss/v"], expected, atol=1e-5)
            else:  # policy loss without the direct KL term
                assert torch.allclose(stats["loss/policy"], (-q_pi).mean(), atol=1e-5)


def test_dac_policy_regulariser_adds_the_sac_code_gaussian_penalty():
    batch = hand_batch(5)
    losses = {}
    for reg in (0.0, 0.3):
        dac = make_dac(disc_updates_per_step=0, policy_reg=reg)
        before = copy.deepcopy(dac)
        (eps,) = next_normals(dac, 1)
        losses[reg] = dac.update(batch)["loss/policy"]
        with torch.no_grad():
            h = F.relu(before.policy.trunk(batch.obs))
            mean, log_std = before.policy.head(h).chunk(2, dim=-1)
            penalty = 0.5 * (log_std.clamp(-20, 2).pow(2).mean() + mean.pow(2).mean())
    # the same draws and networks: the two losses differ by exactly reg * penalty
    assert torch.allclose(losses[0.3] - losses[0.0], 0.3 * penalty, atol=1e-5)
    assert float(penalty) > 0


def test_dac_exact_log_pi_keeps_the_loss_and_adds_the_path_gradient_of_log_pi():
    """exact_log_pi: Eq. 13's value unchanged, its gradient plus that of mean(ind(s) * log pi(f(eps; s)|s))."""
    batch = hand_batch(6)
    losses, first_moments = {}, {}
    for flag in (False, True):
        dac = make_dac(disc_updates_per_step=0, exact_log_pi=flag)
        before = copy.deepcopy(dac)
        (eps,) = next_normals(dac, 1)
        losses[flag] = dac.update(batch)["loss/policy"]
        first_moments[flag] = [dac.policy_optimizer.state[p]["exp_avg"].clone() for p in dac.policy.parameters()]
    ind = before.support_indicator(batch.obs)
    _, log_pi, _, _ = before.policy.sample(batch.obs, eps=eps)
    expected = torch.autograd.grad((ind * log_pi).mean(), list(before.policy.parameters()))
    beta1 = dac.policy_optimizer.defaults["betas"][0]
    assert torch.allclose(losses[True], losses[False], atol=1e-6)
    for m_on, m_off, g in zip(first_moments[True], first_moments[False], expected):  # Adam's m_1 = (1 - b1) g
        torch.testing.assert_close((m_on - m_off) / (1 - beta1), g, rtol=1e-4, atol=1e-6)
    assert max(float(g.abs().max()) for g in expected) > 1e-3


def test_dac_mu_factor_multiplies_the_mu_of_eq15():
    """mu_factor: ind(s) = exp(-mu * mu_factor * err(s)); the fit of Eq. 14 is the same (it does not use mu)."""
    plain, scaled = make_dac(), make_dac(mu_factor=10.0)
    obs = hand_batch(6).obs
    err = plain.support.prediction_error(obs)
    assert torch.equal(err, scaled.support.prediction_error(obs))
    ind, ind10 = plain.support_indicator(obs), scaled.support_indicator(obs)
    torch.testing.assert_close(ind, torch.exp(-100.0 * err))
    torch.testing.assert_close(ind10, torch.exp(-1000.0 * err))
    assert float((ind - ind10).min()) > 0  # every state scores lower with the larger mu
    with pytest.raises(ValueError, match="mu_factor"):
        make_dac(mu_factor=0.0)


def observe_random(algo, n: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    for i in range(n):
        algo.observe(
            Transition(
                i,
                "test",
                0,
                i,
                1,
                "test",
                rng.normal(size=OBS).astype(np.float32),
                rng.uniform(-1, 1, ACT).astype(np.float32),
                0.0,
                0.0,
                rng.normal(size=OBS).astype(np.float32),
                False,
                False,
            )
        )


def row_indicator(dac, obs: torch.Tensor) -> torch.Tensor:
    """Eq. 15 of each state on its own (a batch of one), as the replay stores it."""
    return torch.stack([dac.support_indicator(obs[i : i + 1])[0] for i in range(obs.shape[0])])


def test_dac_replay_stores_each_states_eq15_indicator_and_the_update_reads_it():
    """Each replay row's support indicator is computed once, on its own, when the row is first sampled; the
    update on a sampled batch reads those values and gives the losses of the same batch scored in the update."""
    dac = make_dac(disc_updates_per_step=0)
    observe_random(dac, 40)
    replay = dac.replay
    assert isinstance(replay, ScoredReplay) and replay.pending == list(range(40))
    assert bool(torch.isnan(replay.score[:40]).all())
    twin = copy.deepcopy(dac)
    batch, ind, nstep = dac.sample_scored()
    assert nstep is None  # n_step = 1: Eq. 10's 1-step target
    assert replay.pending == [] and not bool(torch.isnan(replay.score[:40]).any())
    assert torch.equal(replay.score[:40], row_indicator(dac, replay.obs[:40]))
    torch.testing.assert_close(ind, dac.support_indicator(batch.obs), rtol=0, atol=1e-5)
    assert float(ind.max() - ind.min()) > 1e-3  # the states score differently: a column of one value would pass

    stats = copy.deepcopy(twin).update()  # sampled: the stored scores
    same = twin.sample()  # the same draws, then the batch given: scored in the update
    expected = twin.update(same)
    assert torch.equal(same.obs, batch.obs)
    for k in ("loss/policy", "loss/v", "loss/q", "kl_reward", "support/replay"):
        torch.testing.assert_close(stats[k], expected[k], rtol=1e-5, atol=1e-5, msg=k)


def test_dac_stored_indicator_follows_overwrites_refits_and_checkpoints():
    """A row overwritten in the ring is scored again; a new fit of Eq. 14 rescores every row; the scores travel
    in the checkpoint (a resumed run's next update equals the uninterrupted one's exactly), and a checkpoint
    written before the column existed is rescored row by row on load."""
    dac = make_dac(replay_size=24)
    observe_random(dac, 24)
    dac.score_pending(0)
    observe_random(dac, 5, seed=1)  # rows 0-4 overwritten
    assert dac.replay.pending == [0, 1, 2, 3, 4] and bool(torch.isnan(dac.replay.score[:5]).all())
    dac.score_pending(0)
    assert torch.equal(dac.replay.score[:24], row_indicator(dac, dac.replay.obs[:24]))

    old = dac.replay.score[:24].clone()
    dac.set_demonstrations(small_demos(seed=5))  # a new D_E, a new fit
    assert dac.replay.pending == list(range(24))
    dac.score_pending(0)
    assert not torch.equal(dac.replay.score[:24], old)
    assert torch.equal(dac.replay.score[:24], row_indicator(dac, dac.replay.obs[:24]))

    dac.update()
    observe_random(dac, 3, seed=2)  # unscored rows in the checkpoint stay unscored after the load
    tensors, meta = dac.state_dict()
    assert torch.equal(torch.isnan(tensors["replay.score"]), torch.isnan(dac.replay.score[:24]))
    resumed = make_dac(replay_size=24)
    resumed.load_state_dict(tensors, meta)
    assert resumed.replay.pending == dac.replay.pending
    a, b = dac.update(), resumed.update()
    assert {k: float(v) for k, v in a.items()} == {k: float(v) for k, v in b.items()}

    older = make_dac(replay_size=24)
    older.load_state_dict({k: v for k, v in tensors.items() if k != "replay.score"}, meta)
    assert older.replay.pending == list(range(24))
    older.score_pending(0)
    assert torch.equal(older.replay.score[:24], row_indicator(older, older.replay.obs[:24]))


def test_dac_discriminator_step_is_theorem2_bce():
    dac = make_dac()
    demo = hand_batch(4)
    before = copy.deepcopy(dac)
    (eps,) = next_normals(dac, 1)
    stats = dac.update(hand_batch(5), demo_batch=demo)  # Algorithm 1: the discriminator step comes first
    with torch.no_grad():
        a_pi, _ = tanh_gaussian_sample(before.policy, demo.obs, eps)
        d_pi = torch.sigmoid(before.discriminator(demo.obs, a_pi))
        d_e = torch.sigmoid(before.discriminator(demo.obs, demo.actions))
        # Theorem 2: maximise E_pi[log D] + E_piE[log(1 - D)]
        expected = -(torch.log(d_pi).mean() + torch.log(1 - d_e).mean())
    assert torch.allclose(stats["loss/discriminator"], expected, atol=1e-5)


def test_augmented_reward_is_clipped_to_0_M():
    dac = make_dac(M=1.5)
    logits = torch.linspace(-30, 30, 1001)
    ind = torch.rand(1001)
    r = dac.kl_reward(ind, logits)
    assert float(r.min()) >= 0.0 and float(r.max()) <= 1.5
    below = logits <= 0  # logit <= 0: the unclipped reward M - logit >= M is clipped to M
    assert torch.allclose(r[below], ind[below] * 1.5)
    inside = (logits > 0) & (logits < 1.5)
    assert torch.allclose(r[inside], ind[inside] * (1.5 - logits[inside]))
    assert torch.all(r[logits >= 1.5] == 0)


def test_sac_losses_equal_equations():
    cfg = SACConfig(hidden=(16, 16), batch_size=B, warmup_steps=0, device="cpu", gamma=0.95, init_entropy_coef=0.3)
    sac = SAC(EnvSpec(OBS, ACT, -np.ones(ACT), np.ones(ACT)), cfg, seed=5)
    batch = hand_batch(3)
    before = copy.deepcopy(sac)
    eps_next, eps = next_normals(sac, 2)
    stats = sac.update(batch)
    alpha = 0.3
    with torch.no_grad():
        a2, logp2 = tanh_gaussian_sample(before.policy, batch.next_obs, eps_next)
        target = batch.rewards + cfg.gamma * (1 - batch.dones) * (
            before.qf_target(batch.next_obs, a2).min(0).values - alpha * logp2
        )
        q = before.qf(batch.obs, batch.actions)
        expected_q = (0.5 * (q[0] - target) ** 2).mean() + (0.5 * (q[1] - target) ** 2).mean()
    assert torch.allclose(stats["loss/q"], expected_q, atol=1e-4)
    # the policy loss uses the Q networks after their step: alpha * log pi - min Q
    with torch.no_grad():
        a, logp = tanh_gaussian_sample(before.policy, batch.obs, eps)
        expected_pi = (alpha * logp - sac.qf(batch.obs, a).min(0).values).mean()
    # sac.qf is the stepped critic; the policy step does not touch it
    assert torch.allclose(stats["loss/policy"], expected_pi, atol=1e-4)
    assert abs(float(stats["alpha"]) - alpha) < 1e-6


def test_tanh_gaussian_log_prob_matches_sample_log_prob():
    cfg = SACConfig(hidden=(16, 16), device="cpu")
    sac = SAC(EnvSpec(OBS, ACT, -2 * np.ones(ACT), 2 * np.ones(ACT)), cfg, seed=1)
    obs = torch.randn(64, OBS)
    with torch.no_grad():
        a, logp = sac.policy(obs, generator=torch.Generator().manual_seed(0))
        assert torch.allclose(sac.policy.log_prob(obs, a), logp, atol=1e-3)
        assert float(a.abs().max()) <= 2.0


def test_discriminator_logit_converges_to_log_density_ratio():
    """Theorem 2: the optimal logit is log pi(a|s)/pi_E(a|s); two known Gaussians over a 1-D action."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    disc = Discriminator(1, 1, (64, 64))
    opt = torch.optim.Adam(disc.parameters(), lr=3e-3)
    mu_pi, mu_e, sigma = 0.5, -0.5, 0.6
    for _ in range(1500):
        s = torch.rand(512, 1, generator=g)
        a_pi = mu_pi + sigma * torch.randn(512, 1, generator=g)
        a_e = mu_e + sigma * torch.randn(512, 1, generator=g)
        loss = discriminator_loss(disc(s, a_pi), disc(s, a_e))
        opt.zero_grad()
        loss.backward()
        opt.step()
    a = torch.linspace(-1.0, 1.0, 41).unsqueeze(1)
    s = torch.full_like(a, 0.5)
    with torch.no_grad():
        logit = disc(s, a)
    true = ((a - mu_e) ** 2 - (a - mu_pi) ** 2).squeeze(1) / (2 * sigma**2)  # log N(mu_pi)/N(mu_e)
    assert float((logit - true).abs().max()) < 0.35, (logit, true)


def test_rnd_support_near_one_on_demonstrations_and_near_zero_far_away():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    demo = torch.randn(2000, 11, generator=g) * torch.linspace(0.1, 3.0, 11)  # anisotropic scales
    rnd = RNDSupport(11, (64, 64), out_dim=1, normalize=True)
    losses = rnd.fit(demo, epochs=150, lr=1e-3, batch_size=256, generator=g)  # Eq. 14
    assert losses[-1] < losses[0] / 10
    held_out = torch.randn(500, 11, generator=g) * torch.linspace(0.1, 3.0, 11)
    far = held_out + 8.0 * torch.linspace(0.1, 3.0, 11)
    mu = 100.0  # Table 1's Hopper/Ant temperature
    with torch.no_grad():
        on, off = rnd(held_out, mu), rnd(far, mu)  # Eq. 15
    assert float(on.mean()) > 0.8
    assert float(off.mean()) < 0.05
    assert float(on.min()) >= 0.0 and float(on.max()) <= 1.0


def test_dac_set_demonstrations_rejects_wrong_dims():
    dac = make_dac()
    bad = small_demos()
    bad.obs = np.zeros((64, OBS + 1), np.float32)
    with pytest.raises(ValueError, match="dims"):
        dac.set_demonstrations(bad)


def test_table1_values_reach_the_dac_config():
    from dac_ros.config import config_for

    cfg = config_for("dac", "Hopper-v5")
    assert (cfg.alpha, cfg.mu, cfg.M, cfg.batch_size) == (2.0, 100.0, 1.5, 256)
    cfg = config_for("dac", "Humanoid-v5", {"updates_per_step": 2})
    assert (cfg.alpha, cfg.mu, cfg.updates_per_step) == (0.5, 1.0, 2)
    with pytest.raises(ValueError, match="unknown task"):
        config_for("dac", "Hoper-v5")


def test_state_dict_round_trip_in_memory_gives_an_independent_equal_algorithm():
    """load_state_dict(state_dict()) without a file: the copy owns its optimiser moments (no tensor shared with
    the original), so both make the same next updates and neither moves the other."""
    a = make_dac()
    for i in range(3):
        a.update(hand_batch(i))
    b = make_dac()
    b.load_state_dict(*a.state_dict())
    sa, sb = a.update(hand_batch(10)), b.update(hand_batch(10))
    assert {k: float(v) for k, v in sa.items()} == {k: float(v) for k, v in sb.items()}
    for name, m in a.modules().items():
        for (k, x), y in zip(m.state_dict().items(), b.modules()[name].state_dict().values()):
            assert torch.equal(x, y), f"{name}.{k}"
    a.update(hand_batch(11))  # moves a only
    moved = [
        not torch.equal(x, y)
        for name, m in a.modules().items()
        for x, y in zip(m.state_dict().values(), b.modules()[name].state_dict().values())
    ]
    assert any(moved)
    b.update(hand_batch(11))
    for name, m in a.modules().items():
        for (k, x), y in zip(m.state_dict().items(), b.modules()[name].state_dict().values()):
            assert torch.equal(x, y), f"{name}.{k} after the second update"


def test_rnd_fit_window_zero_the_default_runs_every_epoch_and_a_window_stops_once_converged():
    g = torch.Generator().manual_seed(0)
    demo = torch.randn(600, 11, generator=g)
    fitted = {}
    for window in (0, 5):
        torch.manual_seed(0)  # the same initial networks
        rnd = RNDSupport(11, (32, 32), out_dim=1, normalize=True)
        fitted[window] = rnd.fit(
            demo, epochs=120, lr=1e-3, batch_size=256, generator=torch.Generator().manual_seed(1), window=window
        )
    assert len(fitted[0]) == 120
    assert 10 <= len(fitted[5]) < 120  # converged and stopped early
    assert fitted[0][: len(fitted[5])] == fitted[5]  # the same fit up to the stop
    assert make_dac().cfg.rnd_fit_window == 0  # the default: the whole fit
    assert make_dac(rnd_fit_window=5).cfg.rnd_fit_window == 5
    with pytest.raises(ValueError, match="rnd_fit_window"):
        make_dac(rnd_fit_window=-1)
