"""Where an update's time goes, by kind of work (issue 37): torch.profiler over N updates of SAC, DAC (and
DDPGfD) on a filled replay, each event put in one kind:

- gemm: aten::mm / addmm / bmm / baddbmm, listed by shape (M x K x N, batch count) with ms per update and
  GFLOP/s, beside a lone 1024^2 float32 matmul's rate on the same threads (the roofline);
- adam: inductor's fused kernels that step Adam (a kernel whose name holds `lerp` and `sqrt`: adam_'s m.lerp_
  and v.sqrt(); the profile names each C++ kernel: `torch._inductor.config.cpp.enable_kernel_profile`);
- polyak: the target networks' lerp kernels (`lerp` without `sqrt`);
- elementwise: every other inductor kernel (activations, losses, their gradients, the gradients' concatenation);
- entry: the call into the compiled graph: dynamo's guard check (`TorchDynamo Cache Lookup`), the compiled
  region's and the AOT wrapper's own time, the generated Python wrapper's own time (`## Call CompiledFxGraph`:
  its buffer allocations and reinterpretations), tensor metadata ops (empty, as_strided, view, ...);
- copies: aten::copy_ / clone inside the graph (the in-place writes back into the flat buffers);
- outside: the aten ops of the update outside the graph (the replay batch's gather, the policy noise, the bias
  corrections' tensor) and the update's own Python (`graph_update`, the profiler's `update` range less its
  children).

On a shared machine the profiler's times are wall clock, stretched wherever another process held the core; that
stretch falls on every kind in proportion to its time, so the shares hold and the table also gives each kind's
share of the thread's CPU time per update (`time.thread_time` over the same updates unprofiled, one thread).

Eager mode (`--modes eager`): the same kinds, with aten's element-wise ops (`aten::` other than GEMMs and
copies) as elementwise and fused Adam (`_fused_adam_`) as adam.

`--step-loop`: the in-process trainer's env steps (one update per step, as bench_throughput.py's env steps/s),
the thread's CPU time by part (wrappers around each part): the actor's forward (`Actor.act`, numpy -> torch ->
numpy), the simulator (`SimLoop.feed`: MuJoCo and the transition's assembly), storing the transition
(`Algorithm.observe`), the update, the policy hand-off (`Actor.load_weights`), and the rest of the loop's Python.

`--gemm-xla`: the update's GEMM shapes (forward layers, B x in -> out) timed side by side in one process: torch's
addmm (MKL on x86), oneDNN's linear (`torch.ops.mkldnn._linear_pointwise`, what inductor uses for frozen
weights), each a call from Python, and XLA's dot (`jax.jit`, in build/sbx-venv, which also sees torch: the dots
run in a loop inside one program, so no dispatch is counted, as inside SBX's one-program update), interleaved.

Usage: .venv/bin/python benchmarks/diagnostics/diagnose_update_time.py [--algos sac,dac] [--threads 1] [--updates 60]
       [--modes compiled] [--step-loop] [--gemm-xla]
Prints the CPU, torch version and load average first; one table per algorithm and mode; last line JSON.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
GEMMS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm")
ENTRY = (
    "TorchDynamo Cache Lookup",
    "Torch-Compiled Region",
    "AOTDispatcher",
    "## Call CompiledFxGraph",
    "Pregraph bytecode",
    "aten::empty",
    "aten::empty_strided",
    "aten::as_strided",
    "aten::view",
    "aten::reshape",
    "aten::select",
    "aten::expand",
    "aten::resolve_conj",
    "aten::resolve_neg",
    "aten::set_",
    "aten::detach",
    "aten::alias",
    "aten::lift_fresh",
    "aten::_reshape_alias",
    "aten::slice",
    "aten::t",
    "aten::transpose",
    "aten::unsqueeze",
    "aten::squeeze",
    "aten::permute",
    "aten::_unsafe_view",
    "aten::result_type",
    "aten::contiguous",
)
COPIES = ("aten::copy_", "aten::clone")


def gemm_shape(name: str, shapes: list) -> tuple[str, float]:
    """(label 'op b x M x K x N', FLOPs) of one GEMM call from its recorded input shapes."""
    try:
        if name in ("aten::mm", "aten::addmm"):
            a, b = (shapes[0], shapes[1]) if name == "aten::mm" else (shapes[1], shapes[2])
            (m, k), (_, n), batch = a, b, 1
        else:
            a, b = (shapes[0], shapes[1]) if name == "aten::bmm" else (shapes[1], shapes[2])
            (batch, m, k), (_, _, n) = a, b
    except (ValueError, IndexError, TypeError):
        return f"{name[6:]} {shapes}", 0.0
    return f"{name[6:]:8s} {batch}x {m:4d} x {k:4d} x {n:4d}", 2.0 * batch * m * k * n


def inside(ev, names: tuple[str, ...]) -> bool:
    """Whether one of `ev`'s ancestors' names starts with one of `names`."""
    p = ev.cpu_parent
    while p is not None:
        if p.name.startswith(names):
            return True
        p = p.cpu_parent
    return False


def kind_of(ev, compiled: bool) -> str:
    n = ev.name
    if n in GEMMS:
        return "gemm"
    if n.startswith("cpp_") or n.startswith("kernel_cpp") or "fused" in n and not n.startswith("aten::"):
        if "lerp" in n and "sqrt" in n:
            return "adam"
        if "lerp" in n:
            return "polyak"
        return "elementwise"
    if compiled and not inside(ev, ("Torch-Compiled Region",)) and not n.startswith(ENTRY[:5]):
        return "outside"
    if n.startswith(ENTRY):
        return "entry"
    if n in COPIES:
        return "copies"
    if "_fused_adam" in n or "adam" in n.lower():
        return "adam"
    if n.startswith("aten::") and not compiled:
        return "elementwise"
    return "other"


def profile_algo(name: str, mode: str, updates: int) -> dict:
    import torch
    from harness import filled_algorithm
    from torch.profiler import ProfilerActivity, profile, record_function

    compiled = mode == "compiled"
    algo = filled_algorithm(name, "Hopper-v5", compile=compiled)
    for _ in range(15):  # the first compiles
        algo.update()
    t, c = time.perf_counter(), time.thread_time()
    for _ in range(updates):
        algo.update()
    wall, cpu = (time.perf_counter() - t) / updates, (time.thread_time() - c) / updates
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        for _ in range(updates):
            with record_function("update"):
                algo.update()
    events = [e for e in prof.events() if e.name != "update" and inside(e, ("update",))]
    tops = [e for e in prof.events() if e.name == "update"]
    total = sum(e.cpu_time_total for e in tops) / updates / 1e3  # ms per update, under the profiler
    by_kind: dict[str, float] = collections.defaultdict(float)
    by_shape: dict[str, list[float]] = {}
    kernels: dict[str, list[float]] = {}
    for e in events:
        k = kind_of(e, compiled)
        ms = e.self_cpu_time_total / updates / 1e3
        by_kind[k] += ms
        if k == "gemm":
            label, flops = gemm_shape(e.name, e.input_shapes)
            s = by_shape.setdefault(label, [0.0, 0.0, 0.0])
            s[0] += ms
            s[1] += flops / updates
            s[2] += 1 / updates
        elif k in ("adam", "polyak", "elementwise", "other"):
            s = kernels.setdefault(f"{k}: {e.name[:70]}", [0.0, 0.0])
            s[0] += ms
            s[1] += 1 / updates
    update_self = sum(e.self_cpu_time_total for e in tops) / updates / 1e3
    by_kind["outside" if compiled else "python"] += update_self
    del torch
    return {
        "wall_ms": wall * 1e3,
        "cpu_ms": cpu * 1e3,
        "profiled_ms": total,
        "kinds": dict(by_kind),
        "gemm_shapes": by_shape,
        "kernels": kernels,
    }


def matmul_rate(threads: int) -> float:
    import torch

    a, b = torch.randn(1024, 1024), torch.randn(1024, 1024)
    for _ in range(3):
        a @ b
    best = 0.0
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(10):
            a @ b
        best = max(best, 10 * 2 * 1024**3 / (time.perf_counter() - t))
    return best / 1e9


def print_profile(name: str, mode: str, r: dict, peak: float) -> None:
    print(
        f"==== {name} {mode}: {r['wall_ms']:.2f} ms per update unprofiled ({r['cpu_ms']:.2f} ms of the thread's CPU "
        f"time), {r['profiled_ms']:.2f} ms under the profiler (load {os.getloadavg()[0]:.2f})"
    )
    tot = sum(r["kinds"].values())
    print(f"  {'kind':12s} {'profiled':>11s} {'share':>7s} {'x CPU ms':>9s}")
    for k, ms in sorted(r["kinds"].items(), key=lambda kv: -kv[1]):
        print(f"  {k:12s} {ms:8.3f} ms  {ms / tot:6.1%} {ms / tot * r['cpu_ms']:9.3f}")
    print(f"  GEMMs by shape (op, batch x M x K x N; matmul peak 1024^2 {peak:.1f} GFLOP/s):")
    for label, (ms, flops, calls) in sorted(r["gemm_shapes"].items(), key=lambda kv: -kv[1][0]):
        rate = flops / (ms / 1e3) / 1e9 if ms else 0.0
        print(f"    {label:38s} {calls:4.1f} calls  {ms:7.3f} ms  {rate:6.1f} GFLOP/s  {rate / peak:6.1%} of peak")
    print("  largest kernels (self ms per update, calls per update):")
    for label, (ms, calls) in sorted(r["kernels"].items(), key=lambda kv: -kv[1][0])[:12]:
        print(f"    {ms:7.3f} ms {calls:4.1f}x  {label}")


# --- the step loop --------------------------------------------------------------------------------------


def step_loop(name: str, steps: int, compile: bool) -> dict:
    """ms per env step by part of the in-process trainer's loop (one update per step)."""
    import tempfile

    from harness import synthetic_demonstrations

    from dac_ros.algos import ALGORITHMS
    from dac_ros.config import RunConfig
    from dac_ros.envs import env_spec
    from dac_ros.run.demos import save_npz
    from dac_ros.run.trainer import InProcessTrainer

    task = "Hopper-v5"
    demos = ""
    if ALGORITHMS[name].uses_demonstrations:
        demos = tempfile.mktemp(suffix=".npz")
        save_npz(demos, synthetic_demonstrations(*env_spec(task).dims()))
    overrides = {
        "warmup_steps": 1000,
        "device": "cpu",
        "compile": compile,
        **({"rnd_epochs": 1} if name == "dac" else {}),
    }
    run = RunConfig(
        task=task,
        algorithm=name,
        total_steps=1200 + steps,
        eval_interval=0,
        eval_episodes=0,
        demos=demos,
        algo=overrides,
    )
    trainer = InProcessTrainer(run)
    trainer.train(steps=1100)
    parts: dict[str, float] = collections.defaultdict(float)

    def timed(obj, attr: str, label: str) -> None:  # the thread's CPU time in obj.attr (one torch thread)
        f = getattr(obj, attr)

        def wrapper(*a, **k):
            t = time.thread_time()
            try:
                return f(*a, **k)
            finally:
                parts[label] += time.thread_time() - t

        setattr(obj, attr, wrapper)

    algo = trainer.core.algo
    timed(algo, "update", "update")
    timed(algo, "observe", "store (observe)")
    timed(trainer.actor, "act", "actor forward (act)")
    timed(trainer.actor, "load_weights", "policy hand-off")
    timed(trainer.loop, "feed", "simulator (feed)")
    t = time.thread_time()
    trainer.train(steps=steps)
    total = time.thread_time() - t
    out = {k: v / steps * 1e3 for k, v in parts.items()}
    out["loop Python (the rest)"] = (total - sum(parts.values())) / steps * 1e3
    out["total"] = total / steps * 1e3
    return out


# --- GEMM shapes: MKL, oneDNN, XLA -------------------------------------------------------------------------

SHAPES = [(256, 11, 256), (256, 14, 256), (256, 256, 256), (256, 256, 6), (256, 256, 1), (512, 14, 256), (512, 256, 1)]
"""Forward layers of the Hopper-v5 updates (B x in -> out): policy 11 -> 256, Q / discriminator 14 -> 256, hidden
256 -> 256, policy head 256 -> 6, Q / V / D heads 256 -> 1, DAC's discriminator on both action sets (B = 512)."""


def time_fn(f, reps: int) -> float:
    f()
    t = time.perf_counter()
    for _ in range(reps):
        f()
    return (time.perf_counter() - t) / reps


def gemm_worker(threads: int, rounds: int) -> None:
    """In build/sbx-venv: each shape by torch addmm, oneDNN linear and jax.jit dot, interleaved; one JSON line."""
    os.sched_setaffinity(0, set(sorted(os.sched_getaffinity(0))[:threads]))
    import jax
    import jax.numpy as jnp
    import numpy as np
    import torch

    torch.set_num_threads(threads)
    out = {}
    for b, k, n in SHAPES:
        rng = np.random.default_rng(0)
        x, w, bias = (rng.normal(size=s).astype(np.float32) for s in ((b, k), (n, k), (n,)))
        tx, tw, tb = (torch.from_numpy(a) for a in (x, w, bias))
        twt = tw.t()
        jx, jw, jb = (jnp.asarray(a) for a in (x, w.T.copy(), bias))
        reps = max(20, int(2e8 / (2 * b * k * n)))

        def dot_loop(x, w, b, reps=reps):  # reps dots in one program (x + i: none hoisted out of the loop)
            def body(i, acc):
                return acc + ((x + i.astype(x.dtype)) @ w + b)

            return jax.lax.fori_loop(0, reps, body, jnp.zeros((x.shape[0], w.shape[1])))

        dots = jax.jit(dot_loop)

        def addmm(tb=tb, tx=tx, twt=twt):
            return torch.addmm(tb, tx, twt)

        def onednn(tx=tx, tw=tw, tb=tb):
            return torch.ops.mkldnn._linear_pointwise(tx, tw, tb, "none", [], "")

        def xla(jx=jx, jw=jw, jb=jb, dots=dots):
            return dots(jx, jw, jb).block_until_ready()

        runs = {"mkl_addmm": [], "onednn_linear": [], "xla_dot": []}
        for _ in range(rounds):
            runs["mkl_addmm"].append(time_fn(addmm, reps))
            runs["onednn_linear"].append(time_fn(onednn, reps))
            runs["xla_dot"].append(time_fn(xla, 1) / reps)
        out[f"{b}x{k}->{n}"] = {key: min(v) * 1e6 for key, v in runs.items()}
    print(json.dumps({"jax": jax.__version__, "shapes": out}))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algos", default="sac,dac")
    p.add_argument("--modes", default="compiled", help="compiled, eager or both (comma-separated)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--updates", type=int, default=60)
    p.add_argument("--step-loop", action="store_true", help="also the trainer's env step by part")
    p.add_argument("--steps", type=int, default=300, help="env steps of --step-loop")
    p.add_argument("--gemm-xla", action="store_true", help="also the GEMM shapes by MKL, oneDNN and XLA")
    p.add_argument("--rounds", type=int, default=5, help="interleaved rounds of --gemm-xla (best of)")
    p.add_argument("--no-profile", action="store_true", help="skip the update profiles")
    p.add_argument("--gemm-worker", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.gemm_worker:
        gemm_worker(a.threads, a.rounds)
        return 0
    import torch
    import torch._inductor.config as inductor

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from harness import machine

    torch.set_num_threads(a.threads)
    inductor.cpp.enable_kernel_profile = True  # each C++ kernel a profiler event (compiles its own cache entry)
    m = machine()
    print(
        f"CPU {m['cpu']} | {' '.join(m['extensions'])} | {m['cores']} cores | torch {m['torch']} | threads "
        f"{a.threads} | MKL {m['mkl_dispatch']} | load {m['loadavg']}",
        flush=True,
    )
    result: dict = {"machine": m, "threads": a.threads, "updates": a.updates}
    if not a.no_profile:
        peak = matmul_rate(a.threads)
        result["matmul_peak_gflops"] = round(peak, 1)
        for name in a.algos.split(","):
            for mode in a.modes.split(","):
                r = profile_algo(name, mode, a.updates)
                print_profile(name, mode, r, peak)
                result[f"{name}/{mode}"] = {
                    "wall_ms": round(r["wall_ms"], 3),
                    "cpu_ms": round(r["cpu_ms"], 3),
                    "profiled_ms": round(r["profiled_ms"], 3),
                    "kinds_ms": {k: round(v, 3) for k, v in r["kinds"].items()},
                    "gemm_shapes_ms": {k: round(v[0], 3) for k, v in r["gemm_shapes"].items()},
                }
    if a.step_loop:
        for name in a.algos.split(","):
            for mode in a.modes.split(","):
                r = step_loop(name, a.steps, mode == "compiled")
                print(f"==== {name} {mode}: trainer env step by part, CPU ms per step (load {os.getloadavg()[0]:.2f})")
                for k, v in r.items():
                    print(f"  {k:24s} {v:8.3f} ms  {v / r['total']:6.1%}")
                result[f"{name}/{mode}/step_loop_ms"] = {k: round(v, 3) for k, v in r.items()}
    if a.gemm_xla:
        py = ROOT / "build/sbx-venv/bin/python"
        if not py.exists():
            print("--gemm-xla: build/sbx-venv missing (bash benchmarks/speed/setup_sbx.sh)")
        else:
            cmd = [str(py), __file__, "--gemm-worker", "--threads", str(a.threads), "--rounds", str(a.rounds)]
            env = {**os.environ, "OMP_NUM_THREADS": str(a.threads)}
            out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env)
            g = json.loads(out.stdout.strip().splitlines()[-1])
            print(
                f"==== GEMM shapes, us per call (best of {a.rounds} interleaved rounds; jax {g['jax']}; load "
                f"{os.getloadavg()[0]:.2f})"
            )
            print(f"  {'B x in -> out':16s} {'MKL addmm':>10s} {'oneDNN':>10s} {'XLA dot':>10s}  oneDNN/MKL  XLA/MKL")
            for shape, r in g["shapes"].items():
                mkl = r["mkl_addmm"]
                print(
                    f"  {shape:16s} {mkl:10.2f} {r['onednn_linear']:10.2f} {r['xla_dot']:10.2f}  "
                    f"{r['onednn_linear'] / mkl:10.2f} {r['xla_dot'] / mkl:8.2f}"
                )
            result["gemm_xla_us"] = g
    result["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    print(f"load at end {result['loadavg_end']}")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
