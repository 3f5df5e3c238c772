"""How an off-policy update runs: compiled with torch.compile (`AlgoConfig.compile`) and with its hidden
layers in bfloat16 (`AlgoConfig.precision`). The update's equations stay in the algorithm files.

- compile: SAC, DAC and DDPGfD each define their update twice: `update` (eager: `backward()`, torch.optim.Adam)
  and `graph_step`, the same losses written functionally, which `GraphUpdate` compiles as one graph: the
  gradients through `torch.func.grad_and_value` over the parameters passed in as tensors (a network left out
  of the differentiation is frozen by that alone, no `requires_grad_`), Adam as plain tensor ops on the
  optimiser's own state tensors (`adam_`, in place, so `optimizer.state_dict()` and checkpoints stay valid),
  and the Polyak step. Parameters and Adam moments live in one flat buffer per network / optimiser
  (`FlatBuffers`; the module and optimiser tensors are views of it), so the graph takes a handful of tensors.
  What is random stays outside the graph: the algorithm's `graph_update` samples the
  replay batch and draws the policy noise from its generators, in eager mode's order, and passes them in as
  tensors (same generator state after every update as eager mode). Same seed, same mode: bit-identical
  parameters; compiled and eager agree to float rounding (other kernels). Algorithms without a `graph_step`
  have their whole `update` wrapped in torch.compile, split by dynamo where it cannot trace.
- CUDA: the bias corrections of Adam inside the graph (`BIAS_IN_GRAPH`), and with `cuda_graphs` (default) the
  graph replayed as CUDA graphs (mode "reduce-overhead") on flat buffers marked static (`FlatBuffers.mark_static`).
- precision "bf16": the hidden-to-hidden matmuls run under bfloat16 autocast (`networks.MLP`,
  `networks.QEnsemble`); the input layer (17 wide on Hopper) and the narrow output heads stay float32,
  as does everything else. Refused with a ValueError where the hardware has no native bfloat16.
- linear_backend "onednn": every nn.Linear of the networks becomes a `onednn.OneDNNLinear` and every
  EnsembleLinear (QEnsemble's twin critics, seed ensembles) a `onednn.OneDNNEnsembleLinear` (forward and both
  backward GEMMs one oneDNN call each per member, an opaque operator in the graph), from the first update (or
  warm_up) on. CPU and float32 only. linear_backend "onednn_wide": only the layers at least 256 wide on both
  sides (hidden-to-hidden) so; the thin input and output layers stay aten.
"""

from __future__ import annotations

import functools
import math
import os
import sys
import time
import types
from collections.abc import Callable
from typing import Any

import torch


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


def release_compile_workers() -> None:
    """Shut down inductor's pool of compile workers (a subprocess and its threads): after the compile at
    start-up a run needs none, and the learner node should not carry them into its DDS teardown. A later
    compile starts the pool again."""
    try:
        from torch._inductor.async_compile import shutdown_compile_workers

        shutdown_compile_workers()
    except Exception:  # noqa: BLE001 - a private helper of torch: nothing to release where it is missing
        pass


class UpdateRunner:
    """Algorithm.update as configured: applies the precision and the linear backend to the networks and compiles on
    the first call (so the subclass has built its networks), prints one line with the compile time, and falls back
    to eager, announced in one line, where torch.compile is unavailable. An algorithm with `graph_step` has its losses
    written once, there: eager mode runs the same GraphUpdate uncompiled (`GraphUpdate(algo, compile=False)`)."""

    def __init__(self, algo: Any, update: Callable[..., Any]):
        self.algo, self.eager = algo, update
        self.fn: Callable[..., Any] | None = None

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        if self.fn is not None:
            return self.fn(*args, **kwargs)
        algo, cfg = self.algo, self.algo.cfg
        label = type(algo).__name__
        if cfg.precision == "bf16":
            from dac_ros.algos.common.networks import set_hidden_bf16

            for module in algo.modules().values():
                set_hidden_bf16(module)
        if cfg.linear_backend != "aten":
            from dac_ros.algos.common.onednn import set_linear_backend

            for module in algo.modules().values():
                set_linear_backend(module, cfg.linear_backend)
        graph = hasattr(algo, "graph_step")
        if not cfg.compile:
            self.fn = GraphUpdate(algo, compile=False) if graph else self.eager
            return self.fn(*args, **kwargs)
        reason = compile_available()
        if reason:
            print(f"torch.compile unavailable ({reason}); {label} updates run eagerly", file=sys.stderr)
            self.fn = GraphUpdate(algo, compile=False) if graph else self.eager
            return self.fn(*args, **kwargs)
        compiled = GraphUpdate(algo) if hasattr(algo, "graph_step") else torch.compile(self.eager, dynamic=False)
        t = time.perf_counter()
        out = compiled(*args, **kwargs)
        print(
            f"compiled {label} update in {time.perf_counter() - t:.1f} s (cache {inductor_cache_dir()})",
            file=sys.stderr,
        )
        self.fn = compiled
        return out


# ---- the update as one graph (algorithms with graph_update / graph_step) ---------------------------------------

Tensors = dict[str, torch.Tensor]


class FlatParams:
    """A network's parameters inside the compiled graph: one flat tensor and its layout, a tuple of (name,
    offset, numel, shape). `views(flat)` gives name -> slice of `flat` in the parameter's shape, so the forward
    reads the parameters out of the flat tensor and a gradient with respect to it is one flat tensor too."""

    def __init__(self, flat: torch.Tensor, layout: tuple[tuple[str, int, int, tuple[int, ...]], ...]):
        self.flat, self.layout = flat, layout

    @staticmethod
    def single(name: str, tensor: torch.Tensor) -> FlatParams:
        """One free tensor (SAC's log temperature) as a flat network of one parameter (a view of it)."""
        return FlatParams(tensor.reshape(-1), ((name, 0, tensor.numel(), tuple(tensor.shape)),))

    def views(self, flat: torch.Tensor | None = None) -> Tensors:
        f = self.flat if flat is None else flat
        return {k: f[o : o + n].view(shape) for k, o, n, shape in self.layout}


def call(
    module: torch.nn.Module, params: Tensors | FlatParams, *args: Any, method: str = "forward", **kwargs: Any
) -> Any:
    """module.<method>(*args, **kwargs) with the module's parameters replaced by `params` (name -> tensor, or
    a FlatParams' views) for the call: torch.func.functional_call for any method (TanhGaussianPolicy.sample as
    well as forward)."""
    from torch.nn.utils.stateless import _reparametrize_module

    if isinstance(params, FlatParams):
        params = params.views()
    with _reparametrize_module(module, params):
        return getattr(module, method)(*args, **kwargs)


def grad_and_aux(loss: Callable[[Tensors], tuple[torch.Tensor, Any]], params: FlatParams) -> tuple[torch.Tensor, Any]:
    """(d loss / d params.flat, aux) of `loss(name -> parameter) -> (scalar, aux)`, `loss` reading its
    parameters as views of the flat tensor; every tensor `loss` reads besides those is a constant of the
    differentiation (the frozen Q of a policy loss). The gradient is taken per parameter and concatenated:
    inductor writes each into its slice, where the gradient of the slicing itself became one masked sum over
    every parameter per element."""
    grads, (_, aux) = torch.func.grad_and_value(loss, has_aux=True)(params.views())
    return torch.cat([grads[k].reshape(-1) for k, _, _, _ in params.layout]), aux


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


def adam_bias_corrections(t: float, hyper: tuple[float, float, float, float]) -> tuple[float, float]:
    """(lr / (1 - beta1^t), sqrt(1 - beta2^t)) of Adam step t, in float64 (Python floats). Computed before
    the graph and passed in as a tensor: inside it inductor inlined the two float64 pows into the elementwise
    Adam kernel, once per 16 elements (seen: most of a 70k-parameter Adam kernel's time)."""
    lr, beta1, beta2, _ = hyper
    return lr / (1.0 - beta1**t), math.sqrt(1.0 - beta2**t)


def adam_bias_tensor(t: torch.Tensor, hyper: tuple[float, float, float, float]) -> torch.Tensor:
    """adam_bias_corrections of step `t` (a 0-d tensor) as a tensor, in float64, inside the graph: on CUDA,
    where reading the step to the host would wait for the device every update (`BIAS_IN_GRAPH`)."""
    lr, beta1, beta2, _ = hyper
    t = t.double()
    return torch.stack([lr / (1.0 - beta1**t), torch.sqrt(1.0 - beta2**t)])


COMPILE_OPTIONS: dict[str, Any] = {}
"""torch._inductor options of every GraphUpdate compiled after it is set (`torch.compile(options=...)`; empty as
shipped). Benchmarks set it to measure inductor's own leads side by side in one process, e.g. {"cpp_wrapper":
True} (benchmarks/speed/bench_lead_ab.py); it changes which code calls the kernels, not the kernels."""

BIAS_IN_GRAPH: bool | None = None
"""Where GraphUpdate computes Adam's bias corrections: None (the default) inside the graph on CUDA and on the
host on the CPU (bit-identical to eager torch.optim.Adam's float64 arithmetic there); True / False force it
(tests: the in-graph form agrees with the host one to float rounding)."""


def adam_(params: FlatParams, grad: torch.Tensor, state: dict[str, Any]) -> None:
    """One Adam step (Kingma & Ba; torch.optim.Adam's arithmetic, no weight decay) of `params.flat` in place,
    on the flat moments `state["exp_avg"]`, `state["exp_avg_sq"]` (FlatBuffers.bind_adam):
    m <- lerp(m, g, 1 - beta1), v <- beta2 v + (1 - beta2) g^2, t <- t + 1,
    p <- p - lr / (1 - beta1^t) * m / (sqrt(v) / sqrt(1 - beta2^t) + eps), the bias corrections in float64
    (`state["bias"]`: adam_bias_corrections of the new t, in the parameters' dtype). `state["step"]` holds
    every parameter's step (all equal: bind_adam checks), stepped together. "hyper": adam_hyper's."""
    _, beta1, beta2, eps = state["hyper"]
    p, m, v, steps = params.flat, state["exp_avg"], state["exp_avg_sq"], state["step"]
    step_size, bias2_sqrt = state["bias"][0], state["bias"][1]
    with torch.no_grad():
        steps.add_(1.0)
        m.lerp_(grad, 1.0 - beta1)
        v.mul_(beta2).addcmul_(grad, grad, value=1.0 - beta2)
        p.sub_(step_size * m / (v.sqrt() / bias2_sqrt + eps))


def polyak_(target: FlatParams, source: FlatParams, tau: float) -> None:
    """target <- (1 - tau) target + tau source, in place, one op on the flat tensors (networks.polyak_update)."""
    if [(n, s) for _, _, n, s in target.layout] != [(n, s) for _, _, n, s in source.layout]:
        raise ValueError("polyak_: target and source parameters are laid out differently")
    with torch.no_grad():
        target.flat.lerp_(source.flat, tau)


class FlatBuffers:
    """compile=true: every network's parameters as views into one contiguous flat tensor per network, and every
    Adam's exp_avg / exp_avg_sq as views into one flat tensor per optimiser and its per-parameter steps as views
    (0-d) of one step vector: the tensors themselves stay the module's parameters and torch.optim.Adam's state,
    so state_dict, checkpoints and eager Adam see the same layout as before. `intact()` says whether they are
    still views (an optimiser's load_state_dict makes new state tensors): `bind()` then copies them back in."""

    def __init__(
        self,
        modules: dict[str, torch.nn.Module],
        extra: dict[str, torch.Tensor],
        optimizers: dict[str, torch.optim.Optimizer],
    ):
        self.modules, self.extra, self.optimizers = modules, extra, optimizers
        self.bind()

    @staticmethod
    def flatten_(label: str, tensors: list[torch.Tensor]) -> torch.Tensor:
        """One new buffer holding `tensors`' values, each tensor's .data then a view of its slice."""
        if len({(t.dtype, t.device) for t in tensors}) > 1:
            raise ValueError(
                f"{label}: flat buffers need one dtype and device, got "
                f"{sorted({(str(t.dtype), str(t.device)) for t in tensors})}"
            )
        if not tensors:
            return torch.zeros(0)
        flat = torch.cat([t.detach().reshape(-1) for t in tensors])
        o = 0
        for t in tensors:
            t.data = flat[o : o + t.numel()].view(t.shape)
            o += t.numel()
        return flat

    def bind(self) -> None:
        """(Re)build the flat tensors from the current parameters and optimiser state (a copy), rebinding every
        parameter's .data and every Adam state tensor to their views."""
        self.flats, layouts, self.params = {}, {}, []
        for name, m in self.modules.items():
            named = list(m.named_parameters())
            self.flats[name] = self.flatten_(name, [p for _, p in named])
            o, layout = 0, []
            for k, p in named:
                layout.append((k, o, p.numel(), tuple(p.shape)))
                o += p.numel()
            layouts[name] = tuple(layout)
            self.params += [(p, p.data_ptr()) for _, p in named]
        if getattr(self, "layouts", layouts) != layouts:
            raise ValueError("FlatBuffers.bind: the networks' parameter shapes changed")
        self.static = getattr(self, "static", False)
        self.extra_inputs = {k: v.detach() for k, v in self.extra.items()}
        """The free tensors as the graph takes them: detached aliases, made once (a static input is marked on
        the tensor object, so a fresh alias per update would be a new, unmarked input)."""
        self.layouts = getattr(self, "layouts", layouts)  # the same object: the compiled graph's guards hold
        self.opt_state, self.opt_checks = {}, []
        for name, opt in self.optimizers.items():
            self.opt_state[name] = self.bind_adam(name, opt)
            self.opt_checks.append(
                (
                    opt,
                    opt.state,
                    [
                        (opt.state[p], opt.state[p]["exp_avg"], opt.state[p]["exp_avg_sq"], opt.state[p]["step"])
                        for p in opt.param_groups[0]["params"]
                    ],
                )
            )
        if self.static:
            self.mark_static()

    def mark_static(self) -> None:
        """CUDA graphs: declare every flat tensor a static input (torch._dynamo.mark_static_address), which the
        graph may then update in place without cudagraph trees copying it or skipping the graph; again after
        every bind() (a load's new tensors re-record the graph)."""
        self.static = True
        tensors = [*self.flats.values(), *self.extra_inputs.values()]
        tensors += [t for st in self.opt_state.values() for t in st.values()]
        for t in tensors:
            torch._dynamo.mark_static_address(t)

    def bind_adam(self, label: str, opt: torch.optim.Optimizer) -> dict[str, torch.Tensor]:
        """The optimiser's state (adam_state: created as Adam's first step would) copied into flat exp_avg,
        exp_avg_sq and step tensors, its per-parameter state then views of them."""
        state = adam_state(opt)
        steps = {float(t) for t in state["step"]}
        if len(steps) > 1:
            raise ValueError(
                f"{label}: the compiled update steps all parameters together; their Adam steps differ ({sorted(steps)})"
            )
        out = {k: self.flatten_(f"{label}.{k}", state[k]) for k in ("exp_avg", "exp_avg_sq")}
        out["step"] = torch.stack([t.detach().reshape(()) for t in state["step"]])
        for i, p in enumerate(opt.param_groups[0]["params"]):
            st = opt.state[p]
            for k in ("exp_avg", "exp_avg_sq"):  # flatten_ set .data; the state dict holds the same tensors
                st[k] = state[k][i]
            st["step"] = out["step"][i]
        return out

    def intact(self) -> bool:
        """Whether every parameter and Adam state tensor is still the view bind() made."""
        for p, ptr in self.params:
            if p.data_ptr() != ptr:
                return False
        for opt, state_obj, entries in self.opt_checks:
            if opt.state is not state_obj:
                return False
            for st, m, v, t in entries:
                if st.get("exp_avg") is not m or st.get("exp_avg_sq") is not v or st.get("step") is not t:
                    return False
        return True


def own_code(method: Callable[..., Any]) -> Callable[..., Any]:
    """`method` bound to a private copy of its code object: dynamo keeps its compiled graphs (and counts its
    recompile limit) per code object, so each algorithm instance gets its own instead of sharing one."""
    f = method.__func__  # type: ignore[attr-defined]
    g = types.FunctionType(f.__code__.replace(), f.__globals__, f.__name__, f.__defaults__, f.__closure__)
    return types.MethodType(g, method.__self__)  # type: ignore[attr-defined]


class GraphUpdate:
    """compile=true for an algorithm with `graph_update(run, *args, **kwargs)` (the eager driver: sampling,
    draws, counters, priorities; it calls `run(inputs)` once per gradient step) and `graph_step(nets, extra,
    opts, inputs)` (one gradient step on tensors only, compiled as one graph; `nets`: name -> FlatParams,
    `opts`: name -> the flat Adam state and its hyper-parameters). `graph_optimizers` maps each optimiser to
    the network (or free tensor) it steps; checked here against the optimisers' parameters. The graph's inputs
    are the flat tensors of FlatBuffers (one per network, three per optimiser), not one per parameter.
    `compile=False`: the same function run eagerly (compile=false's update: each loss is written once, in
    graph_step, and eager and compiled differ only by inductor's float rounding)."""

    def __init__(self, algo: Any, compile: bool = True):
        self.algo = algo
        label = type(algo).__name__
        modules, extra = algo.modules(), algo.extra_tensors()
        self.hyper, owners = {}, {}
        for name, opt in algo.optimizers().items():
            owner = algo.graph_optimizers.get(name)
            own = list(modules[owner].parameters()) if owner in modules else [extra[owner]] if owner in extra else []
            if [id(p) for p in opt.param_groups[0]["params"]] != [id(p) for p in own]:
                raise ValueError(f"{label}.graph_optimizers: {name} does not step exactly the parameters of {owner!r}")
            self.hyper[name] = adam_hyper(f"{label}.{name}", opt)
            owners[name] = opt
        self.buffers = FlatBuffers(modules, extra, owners)
        cuda = any(t.is_cuda for t in self.buffers.flats.values())
        self.bias_in_graph = cuda if BIAS_IN_GRAPH is None else BIAS_IN_GRAPH
        self.cudagraphs = compile and cuda and bool(getattr(algo.cfg, "cuda_graphs", False))
        """compile=true on CUDA: replayed as CUDA graphs (mode "reduce-overhead"), on static flat buffers."""
        if self.cudagraphs:
            self.buffers.mark_static()
        self.graph = own_code(self.graph_fn)
        # dynamic=False: shapes are fixed for a run. Left to dynamo's automatic dynamic shapes, an earlier compile
        # of graph_fn in the process (another algorithm, seed count or size: the same function name and line)
        # marked the flat buffers' sizes dynamic, and this graph came out symbolic-shaped: other kernels, other
        # float rounding, and a result that depended on what had run in the process before
        if not compile:
            self.step = self.graph
            return
        if COMPILE_OPTIONS:  # torch.compile takes a mode or options, not both: "reduce-overhead" is CUDA graphs
            options = {**COMPILE_OPTIONS, **({"triton.cudagraphs": True} if self.cudagraphs else {})}
            self.step = torch.compile(self.graph, dynamic=False, options=options)
            return
        self.step = torch.compile(self.graph, dynamic=False, mode="reduce-overhead" if self.cudagraphs else None)

    def graph_fn(self, nets: Tensors, extra: Tensors, opts: dict[str, Any], inputs: dict[str, Any]) -> Any:
        """The compiled function: the flat tensors wrapped as FlatParams and the hyper-parameters added, then
        the algorithm's graph_step."""
        layouts = self.buffers.layouts
        nets_ = {k: FlatParams(v, layouts[k]) for k, v in nets.items()}
        names = [k for k in opts if k != "bias"]
        bias: torch.Tensor | list[torch.Tensor]
        if "bias" in opts:
            bias = opts["bias"]
        else:  # bias_in_graph: from each optimiser's step vector, for the step about to be taken
            bias = [
                adam_bias_tensor(opts[k]["step"][0] + 1.0, self.hyper[k]).to(opts[k]["exp_avg"].dtype) for k in names
            ]
        opts_ = {k: {**opts[k], "hyper": self.hyper[k], "bias": bias[i]} for i, k in enumerate(names)}
        return self.algo.graph_step(nets_, extra, opts_, inputs)

    def inputs(self) -> tuple[Tensors, Tensors, dict[str, Any]]:
        """(nets, extra, opts) of the next step: the flat tensors (rebound first where a load replaced them),
        and opts["bias"]: each optimiser's bias corrections of its next step, one row per optimiser."""
        b = self.buffers
        if not b.intact():
            b.bind()
        opts: dict[str, Any] = dict(b.opt_state)
        if self.bias_in_graph:
            return b.flats, b.extra_inputs, opts
        bias = [adam_bias_corrections(float(st["step"][0]) + 1.0, self.hyper[k]) for k, st in opts.items()]
        first = next(iter(b.opt_state.values()), None)
        like = first["exp_avg"] if first is not None else b.flats[next(iter(b.flats))]
        opts["bias"] = torch.tensor(bias, dtype=like.dtype, device=like.device).reshape(len(bias), 2)
        return b.flats, b.extra_inputs, opts

    def run(self, inputs: dict[str, Any]) -> dict[str, torch.Tensor]:
        """One compiled gradient step on the algorithm's current parameters and optimiser state. CUDA graphs:
        each call a new step of the graph tree, its outputs copied (the next replay overwrites them)."""
        if not self.cudagraphs:
            return self.step(*self.inputs(), inputs)
        torch.compiler.cudagraph_mark_step_begin()
        out = self.step(*self.inputs(), inputs)
        return {k: v.clone() if torch.is_tensor(v) else v for k, v in out.items()}

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self.algo.graph_update(self.run, *args, **kwargs)
