"""AlgoConfig.linear_backend="onednn" (dac_ros/algos/common/onednn.py): the operator's forward and its gradients
agree with aten's F.linear; OneDNNLinear is an nn.Linear with the same parameters; EnsembleLinear's oneDNN path
(one call per member) agrees with its baddbmm forward and gradients; SAC with the switch runs the operator in the
policy and the critics (and in every layer of a seed ensemble), repeats itself bit for bit and stays close to
aten; the compiled update keeps the operator in one graph and equals the eager onednn update to float rounding;
bad values are refused naming the field."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn
from torch.nn import functional as F

from dac_ros.algos.common import onednn
from dac_ros.algos.common.networks import EnsembleLinear, QEnsemble, TanhGaussianPolicy
from dac_ros.algos.common.onednn import (
    OneDNNEnsembleLinear,
    OneDNNLinear,
    check_linear_backend,
    onednn_available,
    onednn_ensemble_linear,
    onednn_linear,
    set_linear_backend,
)
from dac_ros.config import config_for

sys.path.insert(0, str(Path(__file__).parent))
from test_compiled import TASK, explained_step, parameters, trained  # noqa: E402

assert onednn_available(), "the pinned torch wheel has oneDNN (torch.backends.mkldnn): a set-up without it fails here"
OP = "dac_ros::onednn_linear"
TOL = {"rtol": 1e-5, "atol": 1e-5}


def op_calls(fn) -> int:
    """Calls of the operator while fn() runs (the autograd profiler's events)."""
    with torch.autograd.profiler.profile() as prof:
        fn()
    return sum(1 for e in prof.function_events if e.name == OP)


@pytest.mark.parametrize("shape", [(256, 17, 256), (256, 256, 256), (256, 256, 1), (256, 256, 6), (5, 3, 1), (1, 4, 1)])
@pytest.mark.parametrize("bias", [True, False])
def test_forward_and_gradients_match_aten(shape, bias):
    b, i, o = shape
    gen = torch.Generator().manual_seed(b * 1000 + i * 10 + o)
    x = torch.randn(b, i, generator=gen, requires_grad=True)
    w = (torch.randn(o, i, generator=gen) / i**0.5).requires_grad_()
    c = torch.randn(o, generator=gen).requires_grad_() if bias else None
    dy = torch.randn(b, o, generator=gen) / b**0.5  # dW a sum over the batch of O(1)
    inputs = [t for t in (x, w, c) if t is not None]
    y = onednn_linear(x, w, c)
    got = torch.autograd.grad(y, inputs, dy)
    ref_y = F.linear(x, w, c)
    ref = torch.autograd.grad(ref_y, inputs, dy)
    torch.testing.assert_close(y, ref_y, **TOL)
    for g, r in zip(got, ref):  # dX, dW (and db)
        torch.testing.assert_close(g, r, **TOL)
    assert op_calls(lambda: torch.autograd.grad(onednn_linear(x, w, c), inputs, dy)) == 3  # forward, dX, dW


def test_leading_dims_strided_inputs_and_torch_func_grad_match_aten():
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(2, 7, 5, generator=gen)
    p = {"w": torch.randn(3, 5, generator=gen) / 5**0.5, "b": torch.randn(3, generator=gen)}

    def loss(lin, q):
        return torch.tanh(lin(x, q["w"], q["b"])).square().sum()

    torch.testing.assert_close(onednn_linear(x, p["w"], p["b"]), F.linear(x, p["w"], p["b"]), **TOL)
    wt = torch.randn(5, 3, generator=gen).t()  # [3, 5], a transposed view
    xt = torch.randn(10, 9, generator=gen).t()  # [9, 10], transposed
    for a in (xt[:, :5], xt[:, ::2], torch.randn(9, 10, generator=gen)[:, ::2]):  # transposed, strided, neither
        assert a.shape == (9, 5)
        torch.testing.assert_close(onednn_linear(a, wt, None), F.linear(a, wt), **TOL)
    got, ref = torch.func.grad(lambda q: loss(onednn_linear, q))(p), torch.func.grad(lambda q: loss(F.linear, q))(p)
    for k in p:
        torch.testing.assert_close(got[k], ref[k], **TOL)


def test_onednn_linear_is_an_nn_linear_with_the_same_parameters_and_set_linear_backend_converts_in_place():
    torch.manual_seed(0)
    a = nn.Linear(4, 3)
    torch.manual_seed(0)
    b = OneDNNLinear(4, 3)
    assert a.state_dict().keys() == b.state_dict().keys()
    assert all(torch.equal(a.state_dict()[k], b.state_dict()[k]) for k in a.state_dict())
    policy = TanhGaussianPolicy(3, 2, (8, 8), [-1.0, -1.0], [1.0, 1.0])
    before = {k: v.clone() for k, v in policy.state_dict().items()}
    weight = policy.head.weight
    set_linear_backend(policy, "onednn")
    linears = [m for m in policy.modules() if isinstance(m, nn.Linear)]
    assert len(linears) == 3 and all(type(m) is OneDNNLinear for m in linears)
    assert policy.head.weight is weight and policy.state_dict().keys() == before.keys()
    obs = torch.randn(5, 3)
    out = policy(obs, deterministic=True)[0]
    assert op_calls(lambda: policy(obs, deterministic=True)) == 3
    set_linear_backend(policy, "aten")
    assert all(type(m) is nn.Linear for m in policy.modules() if isinstance(m, nn.Linear))
    torch.testing.assert_close(out, policy(obs, deterministic=True)[0], **TOL)


def aten_ensemble(x, w, b):
    """EnsembleLinear's aten forward (baddbmm, a 2-D input broadcast to every member)."""
    return torch.baddbmm(b, x.unsqueeze(0).expand(w.shape[0], -1, -1) if x.dim() == 2 else x, w)


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("dims", [(14, 256), (256, 256), (256, 1), (5, 3)])
@pytest.mark.parametrize("shared", [True, False])  # QEnsemble's first layer ([B, in]) or a later one ([n, B, in])
def test_ensemble_forward_and_gradients_match_aten(n, dims, shared):
    i, o = dims
    gen = torch.Generator().manual_seed(n * 1000 + i * 10 + o)
    x = torch.randn(*(() if shared else (n,)), 256, i, generator=gen, requires_grad=True)
    w = (torch.randn(n, i, o, generator=gen) / i**0.5).requires_grad_()
    b = torch.randn(n, 1, o, generator=gen).requires_grad_()
    dy = torch.randn(n, 256, o, generator=gen) / 16
    y = onednn_ensemble_linear(x, w, b)
    ref_y = aten_ensemble(x, w, b)
    torch.testing.assert_close(y, ref_y, **TOL)
    for g, r in zip(torch.autograd.grad(y, (x, w, b), dy), torch.autograd.grad(ref_y, (x, w, b), dy)):
        torch.testing.assert_close(g, r, **TOL)  # dX, dW, db
    assert op_calls(lambda: torch.autograd.grad(onednn_ensemble_linear(x, w, b), (x, w, b), dy)) == 3 * n


@pytest.mark.parametrize("n", [2, 3])
def test_qensemble_with_onednn_keeps_its_parameters_and_matches_aten(n):
    torch.manual_seed(n)
    q = QEnsemble(11, 3, (32, 32), n=n)
    before = {k: v.clone() for k, v in q.state_dict().items()}
    weight = q.layers[1].weight
    obs, act = torch.randn(7, 11), torch.randn(7, 3)
    ref = q(obs, act)
    ref_g = torch.autograd.grad(ref.square().sum(), list(q.parameters()))
    set_linear_backend(q, "onednn")
    assert all(type(m) is OneDNNEnsembleLinear for m in q.layers) and q.layers[1].weight is weight
    assert q.state_dict().keys() == before.keys() and all(torch.equal(v, before[k]) for k, v in q.state_dict().items())
    out = q(obs, act)
    torch.testing.assert_close(out, ref, **TOL)
    for g, r in zip(torch.autograd.grad(out.square().sum(), list(q.parameters())), ref_g):
        torch.testing.assert_close(g, r, **TOL)
    assert op_calls(lambda: q(obs, act)) == 3 * n
    set_linear_backend(q, "onednn", min_width=32)  # the hidden-to-hidden layer alone
    assert [type(m) for m in q.layers] == [EnsembleLinear, OneDNNEnsembleLinear, EnsembleLinear]
    torch.testing.assert_close(q(obs, act), ref, **TOL)
    set_linear_backend(q, "aten")
    assert all(type(m) is EnsembleLinear for m in q.layers)
    assert torch.equal(q(obs, act), ref)  # aten: the same kernels as before, bit for bit


def test_onednn_wide_puts_only_the_layers_at_least_256_wide_in_onednn():
    wide, narrow = QEnsemble(11, 3, (256, 256), n=2), QEnsemble(11, 3, (32, 32), n=2)
    set_linear_backend(wide, "onednn_wide")
    set_linear_backend(narrow, "onednn_wide")
    assert [type(m) for m in wide.layers] == [EnsembleLinear, OneDNNEnsembleLinear, EnsembleLinear]
    assert all(type(m) is EnsembleLinear for m in narrow.layers)  # nothing 256 wide: all aten
    policy = TanhGaussianPolicy(11, 3, (256, 256), -np.ones(3), np.ones(3))
    set_linear_backend(policy, "onednn_wide")
    kinds = {type(m) for m in policy.modules() if isinstance(m, nn.Linear)}
    assert kinds == {nn.Linear, OneDNNLinear}
    assert all(
        (type(m) is OneDNNLinear) == (min(m.in_features, m.out_features) >= 256)
        for m in policy.modules()
        if isinstance(m, nn.Linear)
    )
    cfg = config_for("sac", TASK, {"linear_backend": "onednn_wide"})
    assert cfg.linear_backend == "onednn_wide"
    with pytest.raises(ValueError, match=r"linear_backend='onednn_wide' runs float32 GEMMs only"):
        config_for("sac", TASK, {"linear_backend": "onednn_wide", "precision": "bf16"})


@pytest.mark.parametrize("name", ["sac", "dac"])
def test_onednn_update_runs_the_operator_repeats_itself_and_stays_close_to_aten(name):
    a = trained(name, 5, linear_backend="onednn")
    assert type(a.policy.head) is OneDNNLinear  # the switch reached the networks
    assert all(type(m) is OneDNNEnsembleLinear for m in a.qf.layers)  # the twin critics too
    calls = op_calls(a.update)
    assert calls > 0  # and the update runs the operator
    b = trained(name, 6, linear_backend="onednn")
    assert all(torch.equal(p, q) for p, q in zip(parameters(a), parameters(b)))  # bit-identical within the mode
    aten = trained(name, 6)
    assert type(aten.policy.head) is nn.Linear and op_calls(aten.update) == 0
    b.update()
    for p, q in zip(parameters(b), parameters(aten)):  # 7 updates each: float rounding apart, not more
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-5)
    for key, module in a.modules().items():
        if key.startswith("qf"):  # the critics (and SAC's target critics) back to aten
            set_linear_backend(module, "aten")
    assert 0 < op_calls(a.update) < calls  # the critics' calls are among them


def test_compiled_onednn_update_is_one_graph_with_the_operator_and_equals_eager():
    algo = trained("sac", 0, linear_backend="onednn", compile=True)
    for module in algo.modules().values():
        set_linear_backend(module, "onednn")  # as the first update would (UpdateRunner), for explain
    explained = explained_step(algo)
    for e, _ in explained:
        assert e.graph_count == 1 and not e.break_reasons, [r.reason for r in e.break_reasons]
        calls = [n for g in e.graphs for n in g.graph.nodes if n.target is torch.ops.dac_ros.onednn_linear.default]
        # forward only: the policy's 3 layers at the next and the current observations (6); the twin critics'
        # 3 layers x 2 members at (next obs, next action) for the target, (obs, action) for the loss and (obs,
        # policy action) for the policy loss
        assert len(calls) == 6 + 3 * 3 * 2, len(calls)
    compiled = trained("sac", 3, linear_backend="onednn", compile=True)
    eager = trained("sac", 3, linear_backend="onednn", compile=False)
    assert type(compiled.policy.head) is OneDNNLinear
    for p, q in zip(parameters(compiled), parameters(eager)):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-5)


def test_bad_values_are_refused_naming_the_field(monkeypatch):
    with pytest.raises(ValueError, match=r"SACConfig\.linear_backend: 'mkl' is not one of aten, onednn, onednn_wide"):
        config_for("sac", TASK, {"linear_backend": "mkl"})
    with pytest.raises(ValueError, match=r"linear_backend='onednn' runs float32 GEMMs only.*precision='bf16'"):
        config_for("sac", TASK, {"linear_backend": "onednn", "precision": "bf16"})
    with pytest.raises(ValueError, match=r"linear_backend='onednn' runs on the CPU only"):
        check_linear_backend("onednn", torch.device("cuda"))
    check_linear_backend("aten", torch.device("cuda"))
    monkeypatch.setattr(onednn, "onednn_available", lambda: False)
    with pytest.raises(ValueError, match=r"SACConfig\.linear_backend: 'onednn' needs oneDNN"):
        config_for("sac", TASK, {"linear_backend": "onednn"})
    with pytest.raises(ValueError, match=r"AlgoConfig\.linear_backend='onednn' needs oneDNN"):
        check_linear_backend("onednn", torch.device("cpu"))
    assert config_for("sac", TASK, {}).linear_backend == "aten"


def test_seed_ensemble_with_onednn_converts_every_layer_and_stays_close_to_aten():
    ens = trained("sac", 2, seeds=[3, 4], linear_backend="onednn")
    assert all(type(m) is OneDNNEnsembleLinear for m in ens.policy.modules() if isinstance(m, EnsembleLinear))
    assert all(type(m) is OneDNNEnsembleLinear for m in ens.qf.layers) and ens.qf.layers[0].weight.shape[0] == 4
    aten = trained("sac", 2, seeds=[3, 4])
    for p, q in zip(parameters(ens), parameters(aten)):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-5)
