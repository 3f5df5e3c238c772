"""How an off-policy update runs: compiled with torch.compile (`AlgoConfig.compile`) and with its hidden
layers in bfloat16 (`AlgoConfig.precision`). The update's equations stay in the algorithm files.

- compile: SAC, DAC and DDPGfD each define their update twice: `update` (eager: `backward()`, torch.optim.Adam)
  and `graph_step`, the same losses written functionally, which `GraphUpdate` compiles as one graph: the
  gradients through `torch.func.grad_and_value` over the parameters passed in as tensors (a network left out
  of the differentiation is frozen by that alone, no `requires_grad_`), Adam as plain tensor ops on the
  optimiser's own state tensors (`adam_`, in place, so `optimizer.state_dict()` and checkpoints stay valid),
  and the Polyak step. What is random stays outside the graph: the algorithm's `graph_update` samples the
  replay batch and draws the policy noise from its generators, in eager mode's order, and passes them in as
  tensors (same generator state after every update as eager mode). Same seed, same mode: bit-identical
  parameters; compiled and eager agree to float rounding (other kernels). Algorithms without a `graph_step`
  have their whole `update` wrapped in torch.compile, split by dynamo where it cannot trace.
- precision "bf16": the hidden-to-hidden matmuls run under bfloat16 autocast (`networks.MLP`,
  `networks.QEnsemble`); the input layer (17 wide on Hopper) and the narrow output heads stay float32,
  as does everything else. Refused with a ValueError where the hardware has no native bfloat16.
"""

from __future__ import annotations

import functools
import os
import sys
import time
import types
from collections.abc import Callable
from typing import Any

import torch


def cpu_flags() -> set[str]:
    """The CPU's feature flags from /proc/cpuinfo (empty where that file does not exist)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def native_bf16(device: torch.device) -> bool:
    """True where bfloat16 matmuls run natively: AMX or AVX512-BF16 (oneDNN) on the CPU, Ampere+ on CUDA."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return bool(cpu_flags() & {"amx_bf16", "avx512_bf16"}) and torch.backends.mkldnn.is_available()


def check_precision(precision: str, device: torch.device) -> None:
    """ValueError when `precision` cannot run on `device` (bf16 without native hardware support)."""
    if precision == "bf16" and not native_bf16(device):
        what = "this GPU" if device.type == "cuda" else "this CPU (no amx_bf16 or avx512_bf16 flag)"
        raise ValueError(f"AlgoConfig.precision='bf16' needs native bfloat16 matmuls, which {what} lacks; "
                         "use precision='fp32'")


@functools.cache
def compile_available() -> str:
    """'' when torch.compile works here (a tiny function compiled and run once per process), else why not."""
    try:
        probe = torch.compile(lambda x: torch.relu(x) * 2.0 + 1.0, fullgraph=True)
        probe(torch.ones(4))
    except Exception as e:  # noqa: BLE001 - any failure means: no compiler toolchain, fall back to eager
        return f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
    return ""


def inductor_cache_dir() -> str:
    """Where inductor caches compiled graphs across runs (TORCHINDUCTOR_CACHE_DIR, else torch's default)."""
    try:
        from torch._inductor.runtime.cache_dir_utils import cache_dir

        return cache_dir()
    except Exception:  # noqa: BLE001 - a private helper: name the variable instead
        return os.environ.get("TORCHINDUCTOR_CACHE_DIR", "torch's default inductor cache")


class UpdateRunner:
    """Algorithm.update as configured: applies the precision to the networks and compiles on the first call
    (so the subclass has built its networks), prints one line with the compile time, and falls back to eager,
    announced in one line, where torch.compile is unavailable."""

    def __init__(self, algo: Any, update: Callable[..., Any]):
        self.algo, self.eager = algo, update
        self.fn: Callable[..., Any] | None = None

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        if self.fn is not None:
            return self.fn(*args, **kwargs)
        algo, cfg = self.algo, self.algo.cfg
        label = type(algo).__name__
        if cfg.precision == "bf16":
            from dac_ros.networks import set_hidden_bf16

            for module in algo.modules().values():
                set_hidden_bf16(module)
        if not cfg.compile:
            self.fn = self.eager
            return self.fn(*args, **kwargs)
        reason = compile_available()
        if reason:
            print(f"torch.compile unavailable ({reason}); {label} updates run eagerly", file=sys.stderr)
            self.fn = self.eager
            return self.fn(*args, **kwargs)
        compiled = GraphUpdate(algo) if hasattr(algo, "graph_step") else torch.compile(self.eager)
        t = time.perf_counter()
        out = compiled(*args, **kwargs)
        print(f"compiled {label} update in {time.perf_counter() - t:.1f} s (cache {inductor_cache_dir()})",
              file=sys.stderr)
        self.fn = compiled
        return out


# ---- the update as one graph (algorithms with graph_update / graph_step) ---------------------------------------

Tensors = dict[str, torch.Tensor]


def call(module: torch.nn.Module, params: Tensors, *args: Any, method: str = "forward", **kwargs: Any) -> Any:
    """module.<method>(*args, **kwargs) with the module's parameters replaced by `params` (name -> tensor) for
    the call: torch.func.functional_call for any method (TanhGaussianPolicy.sample as well as forward)."""
    from torch.nn.utils.stateless import _reparametrize_module

    with _reparametrize_module(module, params):
        return getattr(module, method)(*args, **kwargs)


def grad_and_aux(loss: Callable[[Tensors], tuple[torch.Tensor, Any]], params: Tensors) -> tuple[Tensors, Any]:
    """(d loss / d params, aux) of `loss(params) -> (scalar, aux)`; every tensor `loss` reads besides `params`
    is a constant of the differentiation (the frozen Q of a policy loss)."""
    grads, (_, aux) = torch.func.grad_and_value(loss, has_aux=True)(params)
    return grads, aux


def adam_hyper(label: str, opt: torch.optim.Optimizer) -> tuple[float, float, float, float]:
    """(lr, beta1, beta2, eps) of `opt`; ValueError naming `label` for what adam_ does not implement."""
    if not isinstance(opt, torch.optim.Adam) or len(opt.param_groups) != 1:
        raise ValueError(f"{label}: the compiled update steps one torch.optim.Adam parameter group, got {opt!r}")
    g = opt.param_groups[0]
    for key, plain in (("weight_decay", 0), ("amsgrad", False), ("maximize", False), ("decoupled_weight_decay", False)):
        if g.get(key, plain) != plain:
            raise ValueError(f"{label}: the compiled update's Adam has no {key}={g[key]!r}")
    if torch.is_tensor(g["lr"]):
        raise ValueError(f"{label}: the compiled update's Adam takes a float lr")
    return float(g["lr"]), float(g["betas"][0]), float(g["betas"][1]), float(g["eps"])


def adam_state(opt: torch.optim.Optimizer) -> dict[str, list[torch.Tensor]]:
    """The optimiser's own state tensors per parameter (exp_avg, exp_avg_sq, step), created where missing
    exactly as torch.optim.Adam's first step creates them, so its state_dict has the same layout either way."""
    group = opt.param_groups[0]
    out: dict[str, list[torch.Tensor]] = {"exp_avg": [], "exp_avg_sq": [], "step": []}
    for p in group["params"]:
        st = opt.state[p]
        if not st:
            on_param = group.get("fused") or group.get("capturable")
            st["step"] = torch.zeros((), dtype=torch.float32, device=p.device if on_param else "cpu")
            st["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
            st["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
        for k in out:
            out[k].append(st[k])
    return out


def adam_(params: Tensors, grads: Tensors, state: dict[str, Any]) -> None:
    """One Adam step (Kingma & Ba; torch.optim.Adam's arithmetic, no weight decay) of `params` in place:
    m <- lerp(m, g, 1 - beta1), v <- beta2 v + (1 - beta2) g^2, t <- t + 1,
    p <- p - lr / (1 - beta1^t) * m / (sqrt(v) / sqrt(1 - beta2^t) + eps), bias corrections in float64.
    `state`: adam_state's lists (in the order of `params`) and "hyper" (adam_hyper)."""
    lr, beta1, beta2, eps = state["hyper"]
    p, g = list(params.values()), [grads[k] for k in params]
    m, v, steps = state["exp_avg"], state["exp_avg_sq"], state["step"]
    with torch.no_grad():
        torch._foreach_add_(steps, 1.0)
        torch._foreach_lerp_(m, g, 1.0 - beta1)
        torch._foreach_mul_(v, beta2)
        torch._foreach_addcmul_(v, g, g, value=1.0 - beta2)
        for pi, mi, vi, t in zip(p, m, v, steps):
            t64 = t.to(torch.float64)
            step_size = (lr / (1.0 - beta1 ** t64)).to(pi.dtype)
            bias2_sqrt = (1.0 - beta2 ** t64).sqrt().to(pi.dtype)
            pi.sub_(step_size * mi / (vi.sqrt() / bias2_sqrt + eps))


def polyak_(target: Tensors, source: Tensors, tau: float) -> None:
    """target <- (1 - tau) target + tau source, in place (networks.polyak_update on tensors)."""
    with torch.no_grad():
        torch._foreach_lerp_(list(target.values()), [source[k] for k in target], tau)


def own_code(method: Callable[..., Any]) -> Callable[..., Any]:
    """`method` bound to a private copy of its code object: dynamo keeps its compiled graphs (and counts its
    recompile limit) per code object, so each algorithm instance gets its own instead of sharing one."""
    f = method.__func__  # type: ignore[attr-defined]
    g = types.FunctionType(f.__code__.replace(), f.__globals__, f.__name__, f.__defaults__, f.__closure__)
    return types.MethodType(g, method.__self__)  # type: ignore[attr-defined]


class GraphUpdate:
    """compile=true for an algorithm with `graph_update(run, *args, **kwargs)` (the eager driver: sampling,
    draws, counters, priorities; it calls `run(inputs)` once per gradient step) and `graph_step(nets, extra,
    opts, inputs)` (one gradient step on tensors only, compiled as one graph). `graph_optimizers` maps each
    optimiser to the network (or free tensor) it steps; checked here against the optimisers' parameters."""

    def __init__(self, algo: Any):
        self.algo = algo
        label = type(algo).__name__
        modules, extra = algo.modules(), algo.extra_tensors()
        self.hyper = {}
        for name, opt in algo.optimizers().items():
            owner = algo.graph_optimizers.get(name)
            own = list(modules[owner].parameters()) if owner in modules else [extra[owner]] if owner in extra else []
            if [id(p) for p in opt.param_groups[0]["params"]] != [id(p) for p in own]:
                raise ValueError(f"{label}.graph_optimizers: {name} does not step exactly the parameters of {owner!r}")
            self.hyper[name] = adam_hyper(f"{label}.{name}", opt)
        self.step = torch.compile(own_code(algo.graph_step))

    def run(self, inputs: dict[str, Any]) -> dict[str, torch.Tensor]:
        """One compiled gradient step on the algorithm's current parameters and optimiser state."""
        a = self.algo
        nets = {name: {k: p.detach() for k, p in m.named_parameters()} for name, m in a.modules().items()}
        extra = {k: v.detach() for k, v in a.extra_tensors().items()}
        opts = {name: {**adam_state(opt), "hyper": self.hyper[name]} for name, opt in a.optimizers().items()}
        return self.step(nets, extra, opts, inputs)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self.algo.graph_update(self.run, *args, **kwargs)
