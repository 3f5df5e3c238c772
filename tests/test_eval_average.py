"""config.DACConfig.eval_policy_tau: evaluation acts with a Polyak average of the policy. The average follows the
recursion theta_bar <- (1 - tau) theta_bar + tau theta after every step of Eq. 13; training is bit for bit the run
without it; the weights carry both policies (networks.EvalAveragedPolicy) and the actor evaluates with the average
and samples with the live policy; a checkpoint written without it resumes with the average at its policy."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from dac_ros.algos.common.networks import EvalAveragedPolicy
from dac_ros.config import DACConfig, DACPlusConfig
from dac_ros.envs import env_spec
from dac_ros.run.actor import PolicyActor
from dac_ros.run.trainer import InProcessTrainer
from dac_ros.weights import PolicyWeights, WeightsError

sys.path.insert(0, str(Path(__file__).parent))
from test_compiled import TASK, trained  # noqa: E402
from test_training import make_demo_npz, tiny_run  # noqa: E402

TAU = 0.2


def weights_of(algo, layout_data=None, version=1) -> PolicyWeights:
    layout, data = layout_data if layout_data is not None else algo.policy_state()
    return PolicyWeights(version, algo.name, TASK, algo.obs_dim, algo.act_dim, layout, data)


def same(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values(), strict=True))


def test_off_position_is_the_default_and_keeps_no_average():
    assert DACConfig.for_task("Hopper-v5").eval_policy_tau == 0.0
    assert DACPlusConfig.for_task("Hopper-v5").eval_policy_tau == 0.0
    plain = trained("dac", 2)
    assert "policy_average" not in plain.modules() and plain.policy_parts() == ["policy"]
    layout, _ = plain.policy_state()
    assert "eval_average" not in json.loads(layout)["arch"]


def test_the_average_follows_the_policy_by_polyak_and_training_is_unchanged_bit_for_bit():
    plain = trained("dac", 0, exact_log_pi=True)
    avg = trained("dac", 0, exact_log_pi=True, eval_policy_tau=TAU)
    assert same(avg.policy_average, avg.policy)  # the average starts at the policy
    expected = [p.detach().clone() for p in avg.policy.parameters()]
    for _ in range(12):
        plain.update()
        avg.update()
        expected = [(1 - TAU) * e + TAU * p.detach() for e, p in zip(expected, avg.policy.parameters())]
    for name, module in plain.modules().items():  # every network of the run without the switch, bit for bit
        assert same(module, avg.modules()[name]), name
    assert torch.equal(plain.generator.get_state(), avg.generator.get_state())
    for name, opt in plain.optimizers().items():
        other = avg.optimizers()[name].state_dict()["state"]
        for i, st in opt.state_dict()["state"].items():
            assert all(torch.equal(v, other[i][k]) for k, v in st.items()), name
    for e, a in zip(expected, avg.policy_average.parameters(), strict=True):
        torch.testing.assert_close(a, e, rtol=1e-5, atol=1e-6)
    assert not same(avg.policy_average, avg.policy)  # it lags the policy


def test_the_actor_evaluates_with_the_average_and_samples_with_the_live_policy():
    algo = trained("dac", 10, eval_policy_tau=TAU)
    layout, data = algo.policy_state()
    assert json.loads(layout)["arch"]["eval_average"] is True
    assert data.size == 2 * sum(p.numel() for p in algo.policy.state_dict().values())
    actor = PolicyActor(env_spec(TASK), seed=4)
    actor.load_weights(weights_of(algo))
    assert isinstance(actor.policy, EvalAveragedPolicy)
    assert same(actor.policy.live, algo.policy) and same(actor.policy.average, algo.policy_average)
    obs = np.array([0.3, -0.8, 0.5], np.float32)
    o = torch.as_tensor(obs).unsqueeze(0)
    with torch.no_grad():
        a_avg = algo.policy_average(o, deterministic=True)[0][0].numpy()
        a_live = algo.policy(o, deterministic=True)[0][0].numpy()
        sampled = algo.policy(o, generator=torch.Generator().manual_seed(4 + 2_000_003))[0][0].numpy()
    assert np.array_equal(actor.act(obs, deterministic=True), a_avg)
    assert not np.allclose(a_avg, a_live)
    assert np.array_equal(actor.act(obs), sampled)  # the actor's first draw from its sampling generator


def test_an_ensemble_seed_sends_the_single_seed_layout_with_its_own_average():
    ens = trained("dac", 6, seeds=[3, 5], eval_policy_tau=TAU)
    single = trained("dac", 0, eval_policy_tau=TAU)
    layout, data = ens.member_policy_state(1)
    assert layout == single.policy_state()[0]
    actor = PolicyActor(env_spec(TASK), seed=5)
    actor.load_weights(weights_of(ens, (layout, data)))
    assert same(actor.policy.live, ens.member_module("policy", 1))
    assert same(actor.policy.average, ens.member_module("policy_average", 1))
    assert not same(actor.policy.average, ens.member_module("policy_average", 0))


def test_a_checkpoint_without_the_average_resumes_with_the_average_at_its_policy():
    plain = trained("dac", 5)
    avg = trained("dac", 0, eval_policy_tau=TAU)
    tensors, meta = plain.state_dict()
    avg.load_state_dict(tensors, meta)
    assert same(avg.policy, plain.policy) and same(avg.policy_average, plain.policy)
    back = trained("dac", 0)  # and a checkpoint with one loads into a run without it (the average unused)
    back.load_state_dict(*avg.state_dict())
    assert same(back.policy, plain.policy)


def test_weights_whose_eval_average_is_not_a_flag_are_refused_by_name():
    algo = trained("dac", 1, eval_policy_tau=TAU)
    layout, data = algo.policy_state()
    spec = json.loads(layout)
    spec["arch"]["eval_average"] = "yes"
    actor = PolicyActor(env_spec(TASK))
    with pytest.raises(WeightsError, match="eval_average 'yes'"):
        actor.load_weights(weights_of(algo, (json.dumps(spec, sort_keys=True), data)))
    assert actor.policy is None


def test_an_in_process_run_trains_as_without_it_and_evaluates_the_average(tmp_path):
    demos = make_demo_npz(tmp_path)
    runs = {
        tau: InProcessTrainer(
            tiny_run(320, algorithm="dac", demos=demos, algo={"rnd_epochs": 2, "eval_policy_tau": tau})
        )
        for tau in (0.0, 0.05)
    }
    for r in runs.values():
        r.train()
    plain, avg = runs[0.0].core.algo, runs[0.05].core.algo
    for name, module in plain.modules().items():
        assert same(module, avg.modules()[name]), name
    assert (
        [e.env_step for e in runs[0.0].evaluations] == [e.env_step for e in runs[0.05].evaluations] == [150, 300, 320]
    )
    actor = runs[0.05].actor
    assert isinstance(actor.policy, EvalAveragedPolicy) and same(actor.policy.average, avg.policy_average)
    assert not same(avg.policy_average, avg.policy)
