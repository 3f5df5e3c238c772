"""A linear layer whose forward and backward GEMMs run in oneDNN (`AlgoConfig.linear_backend="onednn"`).

On an AVX-512 AMD EPYC torch's default float32 GEMM (MKL through aten's addmm/mm) is slow at this project's
shapes (batch 256, 17->256->256->1); oneDNN's (`torch.ops.mkldnn._linear_pointwise`, X @ W.T + b) took
0.71-0.82x its time for an MLP's eager forward and backward (benchmarks/speed/bench_onednn_linear.py).

`onednn_linear(x, weight, bias)` is the `torch.library` operator `dac_ros::onednn_linear` (y = x @ W.T + b, one
oneDNN GEMM) with a CPU kernel, a fake (meta) kernel and an autograd kernel, so torch.compile (inductor) keeps
it as one opaque extern call in the graph, forward and backward, without a graph break, and the gradients of the
compiled update (`torch.func.grad_and_value`, dac_ros/algos/common/compiled.py) and of eager `backward()` go
through it. The backward calls the same operator for both GEMMs: dX = dY @ W (the operator on dY and W.T) and
dW = dY.T @ X (the operator on dY.T and X.T), the transposes passed as views (oneDNN reads a transposed
operand in place: no copy); db is the sum of dY.
Float32 on the CPU. It agrees with aten's F.linear to float rounding, not bit for bit (other kernels), and is
deterministic (same inputs, same bits).

Why not `torch.library.custom_op` with `register_autograd`: in torch 2.13 the autograd.Function that
register_autograd generates has no `setup_context`, so torch.func.grad refuses it ("In order to use an
autograd.Function with functorch transforms ... it must override the setup_context staticmethod"),
eagerly and under dynamo alike. Nor is a Python autograd.Function (with
setup_context) around an operator without autograd: under torch.func.grad inside torch.compile, dynamo traced
the Function's forward and differentiated that, not the Function's backward (the gradients came out zero; with
custom_op's operator inside, the fake-tensor trace raised the error above). So the operator is defined with
`torch.library.Library` and its autograd kernel registered by hand, as custom_op's own (`torch._library.autograd`)
is, with the one difference that it records the backward node as a single-level Function (what functorch's grad
transform does for a Function it runs), which torch.func.grad accepts.

`OneDNNLinear` is an nn.Linear (same parameters, state_dict keys and initialisation) whose forward calls the
operator; `set_linear_backend` turns a network's nn.Linear layers into it.

`OneDNNEnsembleLinear` is a `networks.EnsembleLinear` (n members, weight [n, in, out], bias [n, 1, out]; the same
parameters and state_dict) whose forward calls the operator once per member, on member i's x, weight[i].T (a view)
and bias[i, 0], and stacks the n outputs (`onednn_ensemble_linear`): n opaque calls forward and 2n backward
(unbind's backward stacks the members' dW, db). torch 2.13 registers no batched float32 oneDNN GEMM to call
instead (the `mkldnn::` linear takes a 2-D weight). Stacking the members' weights into one [n * out, in] GEMM for
the first layer (its input shared by the members) came out ~250x slower eagerly (cause not investigated; perhaps
oneDNN on the strided per-member slices of that output). `set_linear_backend(..., min_width=w)` leaves layers
with fewer than w input or output features on aten (the hidden-to-hidden layers alone in oneDNN:
benchmarks/speed/bench_lead_ab.py --lead onednn_wide).
"""

from __future__ import annotations

import functools
from typing import Any

import torch
from torch import _C, nn

from dac_ros.algos.common.networks import EnsembleLinear

LINEAR_BACKENDS = ("aten", "onednn", "onednn_wide")
"""The values of AlgoConfig.linear_backend: torch's default linear (aten), this module's operator for every
layer (onednn), or for the layers with at least WIDE input and output features only (onednn_wide: the
hidden-to-hidden layers of the 256-wide networks; the thin input and output layers, where oneDNN's call costs
1.3-3.7x MKL's at 2 threads, stay aten)."""
WIDE = 256
"""onednn_wide: the narrower side a layer needs to run in oneDNN (the width the GEMM timings were measured at)."""


@functools.cache
def onednn_available() -> bool:
    """Whether this torch has oneDNN (`torch.backends.mkldnn.is_available()`), which the operator needs."""
    return bool(torch.backends.mkldnn.is_available())


def check_linear_backend(backend: str, device: torch.device | None = None) -> None:
    """ValueError naming AlgoConfig.linear_backend where `backend` cannot run: onednn without oneDNN in this
    torch, or (a device given) on a device other than the CPU."""
    if not backend.startswith("onednn"):
        return
    if not onednn_available():
        raise ValueError(
            f"AlgoConfig.linear_backend={backend!r} needs oneDNN, which this torch lacks "
            "(torch.backends.mkldnn.is_available() is False); use linear_backend='aten'"
        )
    if device is not None and device.type != "cpu":
        raise ValueError(
            f"AlgoConfig.linear_backend={backend!r} runs on the CPU only, not on {device}; use linear_backend='aten'"
        )


_LIB = torch.library.Library("dac_ros", "DEF")
_LIB.define("onednn_linear(Tensor x, Tensor weight, Tensor? bias) -> Tensor")
_OP = torch.ops.dac_ros.onednn_linear.default


def _plain(t: torch.Tensor) -> torch.Tensor:
    """`t` (2-D) as oneDNN reads it without a copy: row-major or its transpose (a view, as the backward passes
    dY.T, X.T and W.T; measured faster than copying them contiguous first); anything else copied contiguous."""
    return t if t.stride(-1) == 1 or t.stride(-2) == 1 else t.contiguous()


def _cpu(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    x2 = x if x.dim() == 2 else x.reshape(-1, x.shape[-1])
    y = torch.ops.mkldnn._linear_pointwise(_plain(x2), _plain(weight), bias, "none", [], "")
    return y if x.dim() == 2 else y.reshape(*x.shape[:-1], weight.shape[0])


_LIB.impl("onednn_linear", _cpu, "CPU")


@torch.library.register_fake("dac_ros::onednn_linear", lib=_LIB)
def _fake(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    return x.new_empty((*x.shape[:-1], weight.shape[0]))


def _below_autograd(keyset: Any, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    with _C._AutoDispatchBelowAutograd():
        return _OP.redispatch(keyset & _C._after_autograd_keyset, x, weight, bias)


class _Backward(torch.autograd.Function):
    """The autograd node of one onednn_linear call (forward: the operator below autograd)."""

    @staticmethod
    def forward(x, weight, bias, keyset):
        return _below_autograd(keyset, x, weight, bias)

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:
        x, weight, bias, _ = inputs
        ctx.save_for_backward(x, weight)
        ctx.has_bias = bias is not None

    @staticmethod
    def backward(ctx, dy):
        x, weight = ctx.saved_tensors
        dy2 = dy.reshape(-1, dy.shape[-1])
        dx = dw = db = None
        if ctx.needs_input_grad[0]:
            dx = _OP(dy2, weight.t(), None).reshape(x.shape)
        if ctx.needs_input_grad[1]:
            dw = _OP(dy2.t(), x.reshape(-1, x.shape[-1]).t(), None)
        if ctx.has_bias and ctx.needs_input_grad[2]:
            db = dy2.sum(0)
        return dx, dw, db, None


def _autograd(keyset: Any, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    if not (_C.is_grad_enabled() and _C._any_requires_grad(x, weight, bias)):
        return _below_autograd(keyset, x, weight, bias)
    from torch._functorch.utils import enable_single_level_autograd_function

    # autograd.Function.apply would route a call under torch.func.grad to functorch's custom_function_call, which
    # has no kernel at the Autograd key this runs at; the single-level apply records the node on the tensors of
    # the current level, as an aten operator's autograd kernel does
    with enable_single_level_autograd_function():
        return super(torch.autograd.Function, _Backward).apply(x, weight, bias, keyset)


_LIB.impl("onednn_linear", _autograd, "Autograd", with_keyset=True)


def onednn_linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    """x @ weight.T + bias (F.linear's arithmetic) as one oneDNN GEMM, differentiable (forward and backward GEMMs
    in oneDNN); x of any leading shape [..., in]. Float32 on the CPU."""
    return _OP(x, weight, bias)


class OneDNNLinear(nn.Linear):
    """nn.Linear whose forward (and backward) is `onednn_linear`: the same parameters, state_dict keys and
    initialisation as nn.Linear, so a network with these layers loads, saves and packs exactly as one without.
    Float32 on the CPU (AlgoConfig.linear_backend)."""

    def forward(self, input: torch.Tensor) -> torch.Tensor:
        return _OP(input, self.weight, self.bias)


def onednn_ensemble_linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """torch.baddbmm(bias, x, weight) (EnsembleLinear's arithmetic) as one oneDNN GEMM per member, differentiable:
    weight [n, in, out], bias [n, 1, out], x [n, ..., in] (member i's input x[i]) or [B, in] (every member's),
    output [n, ..., out]. Float32 on the CPU."""
    xs = (x,) * weight.shape[0] if x.dim() == 2 else x.unbind(0)
    return torch.stack([_OP(xi, wi.t(), bi[0]) for xi, wi, bi in zip(xs, weight.unbind(0), bias.unbind(0))])


class OneDNNEnsembleLinear(EnsembleLinear):
    """EnsembleLinear whose forward (and backward) is `onednn_ensemble_linear`, one oneDNN GEMM per member: the
    same parameters and state_dict as EnsembleLinear (AlgoConfig.linear_backend)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return onednn_ensemble_linear(x, self.weight, self.bias)


def set_linear_backend(module: nn.Module, backend: str, min_width: int = 0) -> None:
    """Run every nn.Linear and EnsembleLinear inside `module` with `backend` (AlgoConfig.linear_backend, applied by
    dac_ros/algos/common/compiled.py as precision is): "onednn" turns each nn.Linear into a `OneDNNLinear`
    and each EnsembleLinear (the twin Q networks of QEnsemble, every layer of a seed ensemble, `stack_seeds`) into a
    `OneDNNEnsembleLinear`, in place (the same parameter tensors, state_dict keys and values); "aten" turns
    them back. `min_width`: a layer with fewer input or output features than this stays (or turns back to) aten
    (min_width=256: the hidden-to-hidden layers alone in oneDNN); "onednn_wide" is "onednn" with min_width WIDE."""
    if backend not in LINEAR_BACKENDS:
        raise ValueError(f"linear_backend {backend!r} is not one of {', '.join(LINEAR_BACKENDS)}")
    if backend == "onednn_wide":
        backend, min_width = "onednn", max(min_width, WIDE)
    for m in module.modules():
        if isinstance(m, nn.Linear) and type(m) in (nn.Linear, OneDNNLinear):
            wide = min(m.in_features, m.out_features) >= min_width
            m.__class__ = OneDNNLinear if backend == "onednn" and wide else nn.Linear
        elif isinstance(m, EnsembleLinear) and type(m) in (EnsembleLinear, OneDNNEnsembleLinear):
            wide = min(m.weight.shape[1:]) >= min_width
            m.__class__ = OneDNNEnsembleLinear if backend == "onednn" and wide else EnsembleLinear
