"""DAC's switches beyond the paper (config.DACConfig: n_step, demo_batch_fraction, critic_layer_norm,
disc_grad_penalty, eval_policy_tau (its own tests: test_eval_average.py); docs/algorithm.md "DAC+: the switches"):
each changes the loss it names to its formula, evaluated independently here; the off position is the paper's update
bit for bit; the compiled update equals the eager one with every switch on, for one seed and for an ensemble; the
n-step replay resumes exactly."""

from __future__ import annotations

import copy
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.nn import functional as F

from dac_ros.algos.common.networks import QEnsemble, VNetwork, discriminator_loss
from dac_ros.algos.common.nstep import NStep, NStepBuilder, nstep_rows, record_of
from dac_ros.algos.common.replay import ScoredReplay
from dac_ros.algos.ddpgfd import demonstration_records
from dac_ros.config import DACConfig
from dac_ros.types import Batch, Transition

sys.path.insert(0, str(Path(__file__).parent))
from test_algorithms import (  # noqa: E402
    ACT,
    OBS,
    B,
    hand_batch,
    make_dac,
    next_normals,
    small_demos,
    tanh_gaussian_sample,
)
from test_compiled import ATOL, RTOL, parameters, trained  # noqa: E402

ALL_ON = {
    "n_step": 3,
    "demo_batch_fraction": 0.5,
    "critic_layer_norm": True,
    "disc_grad_penalty": 1.0,
    "exact_log_pi": True,
    "eval_policy_tau": 0.05,
}
LOG_PI_E_ON = {**ALL_ON, "exact_log_pi": False, "disc_form": "log_pi_e"}


def stream(n: int, episode_len: int = 7, seed: int = 0) -> list[Transition]:
    """n transitions of consecutive episodes (the last step of each truncated, every 5th episode terminated)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        ep, step = divmod(i, episode_len)
        last = step == episode_len - 1
        out.append(
            Transition(
                i,
                "t",
                ep,
                step,
                1,
                "Pendulum-v1",
                rng.normal(size=OBS).astype(np.float32),
                rng.uniform(-1, 1, ACT).astype(np.float32),
                float(rng.normal()),
                1.0,
                rng.normal(size=OBS).astype(np.float32),
                last and ep % 5 == 4,
                last and ep % 5 != 4,
            )
        )
    return out


def test_off_positions_are_the_defaults_and_change_nothing():
    cfg = DACConfig.for_task("Hopper-v5")
    assert (cfg.n_step, cfg.demo_batch_fraction, cfg.critic_layer_norm, cfg.disc_grad_penalty) == (1, 0.0, False, 0.0)
    plain = trained("dac", 20)
    off = trained("dac", 20, n_step=1, demo_batch_fraction=0.0, critic_layer_norm=False, disc_grad_penalty=0.0)
    assert all(torch.equal(p, q) for p, q in zip(parameters(plain), parameters(off)))
    assert all(torch.equal(g, h) for g, h in zip((plain.generator.get_state(),), (off.generator.get_state(),)))
    # n_step = 1 keeps no n-step columns and no builder: the replay stores what ReplayBuffer stores
    assert plain.replay.builder is None and plain.replay.nstep(torch.arange(3)) is None
    assert not any(isinstance(m, torch.nn.LayerNorm) for m in plain.vf.modules()) and not plain.qf.layer_norm


@pytest.mark.parametrize("twin", [True, False])
def test_n_step_target_is_eq10_with_the_n_step_return(twin):
    dac = make_dac(twin_q=twin, disc_updates_per_step=0, n_step=4, gamma=0.97)
    batch = hand_batch(1)
    g = torch.Generator().manual_seed(9)
    nstep = NStep(
        torch.randn(B, generator=g),
        torch.randn(B, OBS, generator=g),
        (torch.rand(B, generator=g) < 0.3).float(),
        0.97 ** torch.randint(1, 5, (B,), generator=g).float(),
    )
    before = copy.deepcopy(dac)
    stats = dac.update(batch, nstep=nstep)
    cfg = dac.cfg
    with torch.no_grad():
        q_hat = cfg.alpha * nstep.rewards + (1 - nstep.dones) * nstep.discounts * before.vf_target(nstep.next_obs)
        q = before.qf(batch.obs, batch.actions)
        expected = sum((0.5 * (q[i] - q_hat) ** 2).mean() for i in range(q.shape[0]))
        one_step = cfg.alpha * batch.rewards + cfg.gamma * (1 - batch.dones) * before.vf_target(batch.next_obs)
        not_expected = sum((0.5 * (q[i] - one_step) ** 2).mean() for i in range(q.shape[0]))
    assert torch.allclose(stats["loss/q"], expected, atol=1e-5)
    assert not torch.allclose(stats["loss/q"], not_expected, atol=1e-3)


def test_n_step_replay_rows_are_the_builders_windows_and_one_step_columns_match():
    n, gamma = 3, 0.9
    replay = ScoredReplay(OBS, ACT, 1000, "cpu", n_step=n, gamma=gamma)
    builder, rows = NStepBuilder(n, gamma), []
    for t in stream(60):
        replay.add_transition(t)
        rows += builder.push(record_of(t))
    assert len(replay) == len(rows) and len(replay.pending) == len(rows)  # every row waits for its Eq. 15 score
    idx = torch.arange(len(rows))
    ns = replay.nstep(idx)
    b = replay.batch(idx)
    for i, r in enumerate(rows):
        assert torch.equal(b.obs[i], torch.as_tensor(r[0])) and float(b.rewards[i]) == pytest.approx(r[2])
        assert float(ns.rewards[i]) == pytest.approx(r[5]) and torch.equal(ns.next_obs[i], torch.as_tensor(r[6]))
        assert float(ns.dones[i]) == r[7] and float(ns.discounts[i]) == pytest.approx(r[8])
    # an episode's last rows have shorter windows: a terminal one does not bootstrap
    assert {round(float(d), 6) for d in ns.discounts} == {round(gamma**k, 6) for k in (1, 2, 3)}
    assert float(ns.dones.max()) == 1.0


def test_n_step_replay_resumes_its_open_window_exactly():
    data = stream(50)
    whole = ScoredReplay(OBS, ACT, 1000, "cpu", n_step=4, gamma=0.95)
    part = ScoredReplay(OBS, ACT, 1000, "cpu", n_step=4, gamma=0.95)
    for t in data[:23]:  # mid-episode: an open window of 2 transitions
        whole.add_transition(t)
        part.add_transition(t)
    assert len(part.builder.pending) == 2
    resumed = ScoredReplay(OBS, ACT, 1000, "cpu", n_step=4, gamma=0.95)
    resumed.load_state_dict(copy.deepcopy(part.state_dict()))
    for t in data[23:]:
        whole.add_transition(t)
        resumed.add_transition(t)
    assert len(whole) == len(resumed)
    for a, b in zip(
        (*whole.batch(torch.arange(len(whole))), *whole.nstep(torch.arange(len(whole)))),
        (*resumed.batch(torch.arange(len(whole))), *resumed.nstep(torch.arange(len(whole)))),
    ):
        assert torch.equal(a, b)
    one_step = ScoredReplay(OBS, ACT, 1000, "cpu")
    with pytest.raises(ValueError, match="n-step columns"):
        resumed.load_state_dict(one_step.state_dict())


def test_demo_rows_n_step_returns_are_ddpgfds_demonstration_windows():
    demos = small_demos(64)
    demos.dones[15] = 1.0  # a terminal row inside the first trajectory
    demos.rewards[:] = np.random.default_rng(2).normal(size=64).astype(np.float32)
    demos.next_obs[:-1] = demos.obs[1:]  # contiguous trajectories: windows span rows ...
    demos.next_obs[15::16] += 1.0  # ... but not from one trajectory (episode id) into the next
    d = Batch(
        *(
            torch.as_tensor(x, dtype=torch.float32)
            for x in (demos.obs, demos.actions, demos.rewards, demos.next_obs, demos.dones)
        )
    )
    rows, ns = nstep_rows(d, 5, 0.9)
    builder, expected = NStepBuilder(5, 0.9), []
    for rec in demonstration_records(demos):
        expected += builder.push(rec)
    expected += builder.flush()
    assert rows.obs.shape[0] == len(expected) == 64
    for i, r in enumerate(expected):
        assert float(ns.rewards[i]) == pytest.approx(r[5], abs=1e-5)
        assert float(ns.discounts[i]) == pytest.approx(r[8]) and float(ns.dones[i]) == r[7]


def test_demo_batch_fraction_puts_d_e_rows_with_their_scores_after_the_same_replay_draws():
    dac, plain = make_dac(demo_batch_fraction=0.25), make_dac()
    for t in stream(40, seed=7):
        dac.observe(t)
        plain.observe(t)
    g = torch.Generator()
    g.set_state(dac.generator.get_state())
    k = dac.demo_rows_per_batch
    assert k == B // 4
    replay_idx = torch.randint(0, len(dac.replay), (B - k,), generator=g)
    demo_idx = torch.randint(0, dac.demos.obs.shape[0], (k,), generator=g)
    batch, ind, nstep = dac.sample_scored()
    assert nstep is None
    assert torch.equal(batch.obs[: B - k], dac.replay.obs[replay_idx])
    assert torch.equal(batch.obs[B - k :], dac.demos.obs[demo_idx])
    assert torch.equal(batch.rewards[B - k :], dac.demos.rewards[demo_idx])  # D_E's recorded (delayed) rewards
    with torch.no_grad():
        assert torch.allclose(ind[B - k :], dac.support(dac.demos.obs[demo_idx], dac.support_mu))
    assert torch.equal(ind[: B - k], dac.replay.score[replay_idx])
    batch0, _, _ = plain.sample_scored()  # the paper's: B replay rows, no D_E row
    assert batch0.obs.shape[0] == B and not any(torch.equal(r, o) for r in batch0.obs for o in plain.demos.obs)


def test_critic_layer_norm_normalises_every_hidden_layer_of_q_and_v():
    torch.manual_seed(0)
    q = QEnsemble(OBS, ACT, (8, 8), n=2, layer_norm=True)
    v = VNetwork(OBS, (8, 8), layer_norm=True)
    obs, act = torch.randn(5, OBS), torch.randn(5, ACT)
    x = torch.cat([obs, act], -1).expand(2, -1, -1)
    for layer in q.layers[:-1]:
        x = F.relu(F.layer_norm(torch.baddbmm(layer.bias, x, layer.weight), (layer.weight.shape[-1],)))
    expected_q = torch.baddbmm(q.layers[-1].bias, x, q.layers[-1].weight).squeeze(-1)
    assert torch.allclose(q(obs, act), expected_q, atol=1e-6)
    lin = [m for m in v.net if isinstance(m, torch.nn.Linear)]
    h = obs
    for m in lin[:-1]:
        h = F.relu(F.layer_norm(m(h), (m.out_features,)))
    assert torch.allclose(v(obs), lin[-1](h).squeeze(-1), atol=1e-6)
    assert sum(isinstance(m, torch.nn.LayerNorm) for m in v.modules()) == 2
    assert not list(p for m in v.modules() if isinstance(m, torch.nn.LayerNorm) for p in m.parameters())


def test_disc_grad_penalty_steps_theorem2_plus_the_zero_centred_action_gradient_penalty():
    lam = 2.5
    dac = make_dac(disc_grad_penalty=lam)
    demo = hand_batch(4)
    before = copy.deepcopy(dac)
    (eps,) = next_normals(dac, 1)
    g = torch.Generator()
    g.set_state(dac.generator.get_state())
    torch.randn(B, ACT, generator=g)  # the policy's eps, then u
    u = torch.rand(B, 1, generator=g)
    stats = dac.update(hand_batch(5), demo_batch=demo)  # the discriminator's step comes first; nothing else moves D
    # independently: the same loss with torch.autograd, and one Adam step of it on a copy
    ref = copy.deepcopy(before)
    with torch.no_grad():
        a_pi, _ = ref.policy(demo.obs, eps=eps)
    a_u = (u * a_pi + (1 - u) * demo.actions).requires_grad_(True)
    (grad_a,) = torch.autograd.grad(ref.discriminator(demo.obs, a_u).sum(), a_u, create_graph=True)
    bce = discriminator_loss(ref.discriminator(demo.obs, a_pi), ref.discriminator(demo.obs, demo.actions))
    total = bce + lam * grad_a.pow(2).sum(-1).mean()
    ref.disc_optimizer.zero_grad()
    total.backward()
    ref.disc_optimizer.step()
    assert torch.allclose(stats["loss/discriminator"], bce.detach(), atol=1e-6)  # the reported loss: Theorem 2's
    for p, q in zip(dac.discriminator.parameters(), ref.discriminator.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)
    plain = copy.deepcopy(before)
    plain.cfg = DACConfig(**{**plain.cfg.__dict__, "disc_grad_penalty": 0.0})
    plain.update(hand_batch(5), demo_batch=demo)
    assert any(
        not torch.allclose(p, q, atol=1e-7)
        for p, q in zip(dac.discriminator.parameters(), plain.discriminator.parameters())
    )


def test_every_switch_on_compiled_equals_eager_and_changes_the_update():
    a = trained("dac", 60, compile=True, **ALL_ON)
    eager = trained("dac", 60, compile=False, **ALL_ON)
    plain = trained("dac", 60, compile=False, exact_log_pi=True)
    assert a.generator.get_state().equal(eager.generator.get_state())
    for p, q in zip(parameters(a), parameters(eager)):
        torch.testing.assert_close(p, q, rtol=RTOL, atol=ATOL)
    assert any(
        not torch.allclose(p, q, rtol=RTOL, atol=ATOL)
        for p, q in zip(parameters(eager), parameters(plain))
        if p.shape == q.shape
    )


def test_every_switch_on_with_disc_form_log_pi_e_in_an_ensemble_compiled_equals_eager():
    seeds = [3, 5]
    a = trained("dac", 20, seeds=seeds, compile=True, **LOG_PI_E_ON)
    eager = trained("dac", 20, seeds=seeds, compile=False, **LOG_PI_E_ON)
    for p, q in zip(parameters(a), parameters(eager)):
        torch.testing.assert_close(p, q, rtol=RTOL, atol=ATOL)
    assert all(
        torch.equal(g, h)
        for g, h in zip((x.get_state() for x in a.generators), (x.get_state() for x in eager.generators))
    )


def test_disc_form_log_pi_e_trains_g_as_log_pi_e_and_eq13_uses_the_exact_log_pi():
    dac = make_dac(disc_form="log_pi_e", disc_updates_per_step=1)
    demo, batch = hand_batch(4), hand_batch(5)
    before = copy.deepcopy(dac)
    eps_d, eps = next_normals(dac, 2)
    stats = dac.update(batch, demo_batch=demo)
    with torch.no_grad():
        a_d, logp_d = before.policy(demo.obs, eps=eps_d)
        # Theorem 2's BCE on logits log pi - g_w: the policy's exact log-density minus the network
        logit_policy = logp_d - before.discriminator(demo.obs, a_d)
        logit_expert = before.policy.log_prob(demo.obs, demo.actions) - before.discriminator(demo.obs, demo.actions)
        expected_disc = discriminator_loss(logit_policy, logit_expert)
    assert torch.allclose(stats["loss/discriminator"], expected_disc, atol=1e-5)
    # Eq. 13 with log pi exact and g_w (after its step) differentiated in a only
    ref = copy.deepcopy(before)
    ref.discriminator.load_state_dict(dac.discriminator.state_dict())
    with torch.no_grad():
        ind = ref.support(batch.obs, ref.support_mu)
    a_pi, log_pi = ref.policy(batch.obs, eps=eps)
    g = ref.discriminator(batch.obs, a_pi)
    q_pi = ref.qf(batch.obs, a_pi).min(0).values
    loss = (ind * (log_pi - g) - q_pi).mean()
    assert torch.allclose(stats["loss/policy"], loss.detach(), atol=1e-5)
    ref.policy_optimizer.zero_grad()
    loss.backward()
    ref.policy_optimizer.step()
    for p, q in zip(dac.policy.parameters(), ref.policy.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)
    # Eq. 9's reward reads the same logit, clipped to (0, M)
    expected_kl = (ind * (dac.cfg.M - (log_pi - g)).clamp(0, dac.cfg.M)).mean()
    assert torch.allclose(stats["kl_reward"], expected_kl.detach(), atol=1e-5)
    with pytest.raises(ValueError, match="exact_log_pi"):
        make_dac(disc_form="log_pi_e", exact_log_pi=True)


def test_dac_plus_is_dac_with_the_screenings_switches_on():
    """DAC+ (`dac_plus`, config.DACPlusConfig) has no update of its own: its defaults are four of DACConfig's
    switches, everything else is DAC's, and a dac_plus run is bit for bit a dac run with those four set."""
    from dataclasses import asdict

    from dac_ros.config import DACPlusConfig

    plus, paper = DACPlusConfig.for_task("Hopper-v5"), DACConfig.for_task("Hopper-v5")
    switches = {"exact_log_pi": True, "demo_batch_fraction": 0.5, "n_step": 10, "critic_layer_norm": True}
    assert {k: getattr(plus, k) for k in switches} == switches
    assert asdict(plus) == {**asdict(paper), **switches}
    small = {"disc_hidden": (32, 32), "rnd_hidden": (32, 32), "rnd_epochs": 1}
    a = trained("dac_plus", 12, **small)
    b = trained("dac", 12, **small, **switches)
    c = trained("dac", 12, **small)
    assert all(torch.equal(p, q) for p, q in zip(parameters(a), parameters(b)))
    assert not all(torch.equal(p, q) for p, q in zip(parameters(a), parameters(c)))


def test_kl_decay_weights_both_kl_terms_by_the_linear_schedule():
    dac = make_dac(disc_updates_per_step=0, kl_decay_updates=10, kl_final_weight=0.2, alpha=2.0, mu=10.0, M=1.5)
    assert [dac.kl_weight(i) for i in (0, 5, 10, 50)] == pytest.approx([1.0, 0.6, 0.2, 0.2])
    dac.updates = 5  # the next update is the sixth: w = 1 - 0.8 * 5 / 10
    batch = hand_batch(6)
    before = copy.deepcopy(dac)
    (eps,) = next_normals(dac, 1)
    stats = dac.update(batch)
    cfg = dac.cfg
    with torch.no_grad():
        ind = torch.exp(-cfg.mu * before.support.prediction_error(batch.obs))  # Eq. 15
        a_pi, _ = tanh_gaussian_sample(before.policy, batch.obs, eps)
        logit = before.discriminator(batch.obs, a_pi)
        q_pi = before.qf(batch.obs, a_pi).min(0).values
        kl_reward = ind * torch.clamp(cfg.M - logit, 0.0, cfg.M)
        expected_policy = (0.6 * ind * logit - q_pi).mean()  # Eq. 13 with its KL term weighted
        expected_v = (0.5 * (before.vf(batch.obs) - (q_pi + 0.6 * kl_reward)) ** 2).mean()  # Eq. 9 likewise
        unweighted_v = (0.5 * (before.vf(batch.obs) - (q_pi + kl_reward)) ** 2).mean()
    assert torch.allclose(stats["loss/policy"], expected_policy, atol=1e-5)
    assert torch.allclose(stats["loss/v"], expected_v, atol=1e-5)
    assert not torch.allclose(stats["loss/v"], unweighted_v, atol=1e-4)
    assert float(stats["kl_weight"]) == pytest.approx(0.6) and dac.updates == 6


def test_kl_decay_off_is_the_paper_bit_for_bit_and_compiled_follows_the_schedule():
    plain = trained("dac", 20)
    off = trained("dac", 20, kl_decay_updates=0, kl_final_weight=0.1)  # the weight is read only with a decay
    assert all(torch.equal(p, q) for p, q in zip(parameters(plain), parameters(off)))
    decayed = {c: trained("dac", 30, compile=c, kl_decay_updates=10, kl_final_weight=0.1) for c in (True, False)}
    for p, q in zip(parameters(decayed[True]), parameters(decayed[False])):  # one graph for every w: no recompile
        torch.testing.assert_close(p, q, rtol=RTOL, atol=ATOL)
    assert not all(torch.equal(p, q) for p, q in zip(parameters(plain), parameters(decayed[False])))
