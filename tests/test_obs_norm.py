"""The running observation normaliser of the on-policy baselines (`OnPolicyConfig.obs_norm`,
docs/baselines.md): its statistics against numpy, TRPO on Humanoid-scale states (finite with the normaliser;
a non-finite natural step refused without it), the statistics as checkpoint state, and the same policy on the
actor side as on the learner's."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dac_ros.algos.common.networks import OBS_NORM_CLIP, OBS_NORM_MIN_VAR, RunningObsNorm, TanhGaussianPolicy
from dac_ros.algos.gail import GAIL
from dac_ros.algos.onpolicy import Rollout
from dac_ros.algos.pofd import POfDBC
from dac_ros.algos.trpo import gaussian_kl, surrogate_objective, trpo_step
from dac_ros.config import GAILConfig, POfDBCConfig
from dac_ros.envs import EnvSpec
from dac_ros.run.actor import PolicyActor
from dac_ros.run.checkpoint import load_checkpoint, save_checkpoint
from dac_ros.weights import PolicyWeights, WeightsError

D, A, N = 24, 4, 256
LOW, HIGH = -0.4 * np.ones(A, np.float32), 0.4 * np.ones(A, np.float32)
SCALE = torch.logspace(0, 3.6, D)
"""Per-dimension magnitudes from 1 to ~4000, as Humanoid-v5's unscaled states (up to ~3785 seen)."""


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def humanoid_scale_rollout(seed: int, n: int = N) -> Rollout:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, D, generator=g) * SCALE + SCALE
    next_obs = torch.randn(n, D, generator=g) * SCALE + SCALE
    actions = torch.rand(n, A, generator=g) * 0.7 - 0.35
    dones, continues = torch.zeros(n), torch.ones(n)
    continues[-1] = 0
    return Rollout(obs, actions, torch.randn(n, generator=g), next_obs, dones, continues)


def make(cls=GAIL, cfg_cls=GAILConfig, **overrides):
    cfg = dict(hidden=(64, 64), disc_hidden=(16, 16), rollout_steps=N, batch_size=64, disc_batch_size=64, device="cpu")
    cfg.update(overrides)
    algo = cls(EnvSpec(D, A, LOW, HIGH, "Humanoid-like"), cfg_cls(**cfg), seed=0)
    expert = humanoid_scale_rollout(99)
    algo.sample_expert = lambda size: (expert.obs[:size] * 0.9, expert.actions[:size])  # no D_E needed
    return algo


def flat_params(module: torch.nn.Module) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in module.parameters()])


def test_running_statistics_equal_numpy_over_the_same_batches_and_the_map_is_the_clipped_standardisation():
    rng = np.random.default_rng(0)
    norm = RunningObsNorm(3)
    x = torch.randn(5, 3)
    assert torch.equal(norm(x), x.clamp(-OBS_NORM_CLIP, OBS_NORM_CLIP))  # no statistics yet: identity, clipped
    batches = [rng.normal(loc=[3000.0, -2.0, 0.5], scale=[400.0, 3.0, 1e-3], size=(n, 3)) for n in (1, 7, 300, 64)]
    seen = []
    for b in batches:
        norm.update(torch.as_tensor(b, dtype=torch.float32))
        seen.append(b.astype(np.float32).astype(np.float64))
        everything = np.concatenate(seen)
        assert norm.count.item() == len(everything)
        np.testing.assert_allclose(norm.mean.numpy(), everything.mean(0), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(norm.var.numpy(), everything.var(0), rtol=1e-9, atol=1e-15)
    obs = torch.tensor([[3000.0, -2.0, 0.5], [1e6, 40.0, 0.6]])
    std = np.sqrt(np.maximum(everything.var(0), OBS_NORM_MIN_VAR))  # dim 2 (std 1e-3): the floor applies
    expected = np.clip((obs.numpy() - everything.mean(0)) / std, -OBS_NORM_CLIP, OBS_NORM_CLIP)
    np.testing.assert_allclose(norm(obs).numpy(), expected, rtol=1e-5, atol=1e-5)
    assert norm(obs)[1, 0].item() == OBS_NORM_CLIP


@pytest.mark.parametrize("cls,cfg_cls", [(GAIL, GAILConfig), (POfDBC, POfDBCConfig)])
def test_trpo_on_humanoid_scale_states_takes_finite_steps_with_the_normaliser(cls, cfg_cls):
    algo = make(cls, cfg_cls)
    for i in range(3):
        before = flat_params(algo.policy)
        stats = algo.update(humanoid_scale_rollout(i))
        after = flat_params(algo.policy)
        assert torch.isfinite(after).all() and torch.isfinite(flat_params(algo.vf)).all()
        assert stats["trpo/nonfinite"].item() == 0.0 and stats["trpo/accepted"].item() == 1.0
        assert not torch.equal(before, after)
        assert 0 < stats["kl"].item() <= 1.5 * algo.cfg.max_kl
    seen = torch.cat([humanoid_scale_rollout(i).obs for i in range(3)]).double()
    for net in (algo.policy, algo.vf):  # pi and V: the same statistics, of the rollouts' states
        assert net.obs_norm.count.item() == 3 * N
        torch.testing.assert_close(net.obs_norm.mean, seen.mean(0))
    assert algo.discriminator.obs_norm.count.item() == 3 * 2 * N  # D: policy and expert states of its batches


def test_without_the_normaliser_the_non_finite_natural_step_is_refused_and_counted():
    algo = make(obs_norm=False)
    for i in range(2):
        before = flat_params(algo.policy)
        stats = algo.update(humanoid_scale_rollout(i))
        assert stats["trpo/nonfinite"].item() == 1.0 and stats["trpo/accepted"].item() == 0.0
        assert torch.equal(flat_params(algo.policy), before)  # kept, not NaN
        assert stats["trpo/nonfinite_total"].item() == i + 1
    assert algo.policy.obs_norm is None and algo.vf.obs_norm is None and algo.discriminator.obs_norm is None


def test_trpo_step_refuses_a_nan_gradient_and_keeps_the_parameters():
    torch.manual_seed(0)
    policy = TanhGaussianPolicy(2, 1, (4,), LOW[:1], HIGH[:1])
    obs = torch.randn(32, 2)
    with torch.no_grad():
        actions, _ = policy(obs)
        logp_old = policy.log_prob(obs, actions)
        mean_old, log_std_old = policy._dist_params(obs)
    adv = torch.randn(32)
    adv[3] = float("nan")
    params = list(policy.parameters())
    before = flat_params(policy)
    stats = trpo_step(
        params,
        lambda: surrogate_objective(policy.log_prob(obs, actions), logp_old, adv),
        lambda: gaussian_kl(mean_old, log_std_old, *policy._dist_params(obs)),
        0.01,
        10,
        0.1,
        10,
    )
    assert torch.equal(flat_params(policy), before)
    assert stats["trpo/nonfinite"].item() == 1.0 and stats["trpo/step_fraction"].item() == 0.0


def test_the_statistics_survive_a_checkpoint_round_trip_and_a_mismatched_checkpoint_is_refused(tmp_path):
    src = make()
    src.update(humanoid_scale_rollout(0))
    src.update(humanoid_scale_rollout(1))
    save_checkpoint(tmp_path / "c", *src.state_dict())  # through the file: on the CPU state_dict() shares storage
    tensors, meta = load_checkpoint(tmp_path / "c")
    for net in ("policy", "vf", "discriminator"):
        assert f"module.{net}.obs_norm.mean" in tensors and f"module.{net}.obs_norm.var" in tensors
    dst = make()
    dst.load_state_dict(tensors, meta)
    for net in ("policy", "vf", "discriminator"):
        a, b = getattr(src, net).obs_norm, getattr(dst, net).obs_norm
        assert b.count.item() == 2 * (N if net != "discriminator" else 2 * N)
        assert torch.equal(a.mean, b.mean) and torch.equal(a.var, b.var) and torch.equal(a.count, b.count)
    # Both continue identically: the next iteration gives the same parameters.
    src.update(humanoid_scale_rollout(2))
    dst.update(humanoid_scale_rollout(2))
    assert torch.equal(flat_params(src.policy), flat_params(dst.policy))
    assert torch.equal(src.policy.obs_norm.mean, dst.policy.obs_norm.mean)
    with pytest.raises(ValueError, match="written with obs_norm=true, this run has obs_norm=false"):
        make(obs_norm=False).load_state_dict(tensors, meta)
    tensors_off, meta_off = make(obs_norm=False).state_dict()
    with pytest.raises(ValueError, match="resume it with obs_norm=false"):
        make().load_state_dict(tensors_off, meta_off)


def test_packed_policy_weights_act_in_a_policy_actor_exactly_as_the_learners_normalised_policy():
    algo = make()
    algo.update(humanoid_scale_rollout(0))
    layout, data = algo.policy_state()
    assert algo.policy_arch()["obs_norm"] is True
    spec = EnvSpec(D, A, LOW, HIGH, "Humanoid-like")
    actor = PolicyActor(spec, seed=0)
    actor.load_weights(PolicyWeights(2, "gail", spec.task, D, A, layout, data, 1))
    assert actor.policy.obs_norm is not None
    obs = (humanoid_scale_rollout(7, n=5).obs * 1.3).numpy()  # unnormalised, partly beyond the seen range
    with torch.no_grad():  # one state at a time, as the actor acts
        learner = np.stack(
            [algo.policy(torch.as_tensor(o).unsqueeze(0), deterministic=True)[0][0].numpy() for o in obs]
        )
        # The same network without its statistics acts differently: they are what the actor received.
        bare = TanhGaussianPolicy(D, A, (64, 64), LOW, HIGH)
        bare.load_state_dict({k: v for k, v in algo.policy.state_dict().items() if not k.startswith("obs_norm.")})
        unnormalised = bare(torch.as_tensor(obs), deterministic=True)[0].numpy()
    for k in range(len(obs)):
        np.testing.assert_array_equal(actor.act(obs[k], deterministic=True), learner[k])
    assert np.abs(unnormalised - learner).max() > 1e-3
    # An architecture claiming a normaliser for a policy kind that has none is refused by name.
    bad = layout.replace('"kind": "TanhGaussianPolicy"', '"kind": "DeterministicPolicy"')
    with pytest.raises(WeightsError, match="obs_norm True is not valid for a DeterministicPolicy"):
        PolicyActor(spec).load_weights(PolicyWeights(2, "gail", spec.task, D, A, bad, data, 1))
