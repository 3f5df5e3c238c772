"""One of issue 37's leads against the shipped compiled update, paired in one process: two instances of an
algorithm built alike (same seed, same filled replay), A compiled as shipped and B compiled with the lead, their
updates timed in alternating blocks (A, B, A, B, ...), each block by wall clock and by the thread's CPU time
(`time.thread_time`: with one torch thread every kernel runs on the calling thread, so the CPU time leaves out
the time other processes held the core, which on a shared machine is most of the spread of the wall clock).
After the timed blocks A and B have made the same updates from the same state: whether their parameters are
bit-identical is printed too (a lead that changes only how the kernels are called keeps them so).

Leads (`--lead`):
- aa: B is A's configuration again (the noise floor of the pairing);
- cpp_wrapper: inductor's C++ wrapper (`compiled.COMPILE_OPTIONS = {"cpp_wrapper": True}`): the graph's kernels
  called from generated C++ instead of generated Python (the graph-entry cost of the profile, diagnose_update_time.py);
- cpp_gemm: inductor's own C++ GEMM templates (AVX-512 micro-kernels, not MKL) as autotuning choices beside
  aten's (`max_autotune`, backends "CPP,ATEN"). As torch 2.13 ships, only bmm/baddbmm (the twin critics) can get
  them: `use_cpp_gemm_template` offers them for mm/addmm only where the weight is a constant module buffer;
- cpp_gemm_only: the same with backends "CPP" alone (no aten choice where the template applies);
- cpp_gemm_mm: cpp_gemm with that constant-weight requirement lifted for mm (not addmm) while B compiles, so
  the policy's and DDPGfD's mm can get the templates too (with backends "CPP" alone addmm would have no choice,
  as in cpp_gemm_only). An experiment in this benchmark only (`any_weight_cpp_gemm`, a scoped monkeypatch of
  torch's `_inductor.kernel.mm`), never in the library.
  It also passes `fx_graph_cache=False`, so that B is compiled afresh rather than taken from a cache entry
  made without the patch (the cache key does not see the patch; the option also makes the keys differ).
- onednn: B is built with `AlgoConfig.linear_backend="onednn"` (every nn.Linear and EnsembleLinear of the
  networks forward and backward in oneDNN, an opaque operator in the graph, one call per ensemble member:
  dac_ros/algos/common/onednn.py), compiled as shipped otherwise; float32 both. Not bit-identical to A (other
  GEMM kernels): "identical" then says no;
- onednn_wide: B is built with `AlgoConfig.linear_backend="onednn_wide"`: oneDNN for the layers at least 256 wide
  on both sides (hidden-to-hidden) only, the narrow input and output layers on aten.
- skip_guards: B compiled with dynamo's guards dropped (`guard_filter_fn=torch.compiler.skip_all_guards_unsafe`,
  a torch.compile option): the graph entry without guard evaluation, the graph-entry part of the profile. Unsafe
  in general (a changed input would not recompile); measured here only, never in the library.
With max_autotune inductor prints each autotuned GEMM's choices and timings ("AUTOTUNE ...") to stderr.

Usage: .venv/bin/python benchmarks/speed/bench_lead_ab.py [--algos sac,dac,ddpgfd] [--lead cpp_wrapper]
       [--threads 1] [--blocks 8] [--updates 50]
Prints the CPU, torch version and load average, one line per algorithm (ms per update by wall clock and by CPU
time, updates/s by wall clock, each with B/A); last line JSON.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CPP_GEMM = {"max_autotune": True, "max_autotune_gemm_backends": "CPP,ATEN"}
CPP_GEMM_ONLY = {"max_autotune": True, "max_autotune_gemm_backends": "CPP"}
LEADS: dict[str, dict] = {
    "aa": {},
    "cpp_wrapper": {"cpp_wrapper": True},
    "cpp_gemm": CPP_GEMM,
    "cpp_gemm_only": CPP_GEMM_ONLY,
    "cpp_gemm_mm": {**CPP_GEMM, "fx_graph_cache": False},
    "onednn": {},
    "onednn_wide": {},
    "skip_guards": {"guard_filter_fn": "skip_all_guards_unsafe"},
}
"""compiled.COMPILE_OPTIONS of each lead's instance B."""
CONFIGS: dict[str, dict] = {"onednn": {"linear_backend": "onednn"}, "onednn_wide": {"linear_backend": "onednn_wide"}}
"""AlgoConfig overrides of a lead's instance B (none: A's config)."""


@contextlib.contextmanager
def any_weight_cpp_gemm():
    """Experiment, this benchmark only: while B compiles, inductor's mm lowering (`tuned_mm`) may offer the C++
    GEMM template for any weight, not only a constant module buffer (torch 2.13's `use_cpp_gemm_template` as
    imported by `torch/_inductor/kernel/mm.py`, called with require_constant_mat2=False, as bmm's already is).
    mm only: lifted for addmm too (`tuned_addmm`), the template's benchmark preprocessor raised IndexError in
    `reorder_and_filter` (results/speed_epyc512/lead_ab_cpp_gemm_mm_addmm_crash.txt)."""
    from torch._inductor.kernel import mm

    original = mm.use_cpp_gemm_template

    def lifted(*args, **kwargs):
        if sys._getframe(1).f_code.co_name == "tuned_mm":
            kwargs["require_constant_mat2"] = False
        return original(*args, **kwargs)

    mm.use_cpp_gemm_template = lifted
    try:
        yield
    finally:
        mm.use_cpp_gemm_template = original


PATCHES = {"cpp_gemm_mm": any_weight_cpp_gemm}
"""A context each lead's instance B is compiled in (none: contextlib.nullcontext)."""


def build(name: str, options: dict, patch=contextlib.nullcontext, overrides: dict | None = None):
    """A filled algorithm with the config `overrides` compiled (its first updates) with `options` as
    compiled.COMPILE_OPTIONS, in the context `patch()`."""
    from harness import filled_algorithm

    from dac_ros.algos.common import compiled

    algo = filled_algorithm(name, "Hopper-v5", compile=True, **(overrides or {}))
    import torch

    compiled.COMPILE_OPTIONS.clear()
    compiled.COMPILE_OPTIONS.update(options)
    if isinstance(options.get("guard_filter_fn"), str):  # torch.compiler's helper of that name
        compiled.COMPILE_OPTIONS["guard_filter_fn"] = getattr(torch.compiler, options["guard_filter_fn"])
    try:
        t = time.perf_counter()
        with patch():
            for _ in range(10):
                algo.update()
        return algo, time.perf_counter() - t
    finally:
        compiled.COMPILE_OPTIONS.clear()


def same_state(a, b) -> bool:
    import torch

    for name, m in a.modules().items():
        for (_, p), (_, q) in zip(m.state_dict().items(), b.modules()[name].state_dict().items()):
            if not torch.equal(p, q):
                return False
    return True


def block(algo, n: int) -> tuple[float, float]:
    """(wall ms, CPU ms) per update over n updates."""
    t, c = time.perf_counter(), time.thread_time()
    for _ in range(n):
        algo.update()
    return (time.perf_counter() - t) / n * 1e3, (time.thread_time() - c) / n * 1e3


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algos", default="sac,dac,ddpgfd")
    p.add_argument("--lead", default="cpp_wrapper", choices=sorted(LEADS))
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--blocks", type=int, default=8, help="timed blocks of each instance, alternated")
    p.add_argument("--updates", type=int, default=50, help="updates per block")
    a = p.parse_args()
    import torch

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from harness import machine

    torch.set_num_threads(a.threads)
    m = machine()
    print(
        f"CPU {m['cpu']} | {' '.join(m['extensions'])} | {m['cores']} cores | torch {m['torch']} | threads "
        f"{a.threads} | lead {a.lead} | load {m['loadavg']}",
        flush=True,
    )
    out: dict = {"machine": m, "threads": a.threads, "lead": a.lead, "blocks": a.blocks, "updates": a.updates}
    print(
        f"{'':8s} {'A ms/upd':>9s} {'B ms/upd':>9s} {'B/A':>6s} {'A cpu':>7s} {'B cpu':>7s} {'B/A cpu':>7s} "
        f"{'A upd/s':>8s} {'B upd/s':>8s} {'B/A':>6s}  identical"
    )
    for name in a.algos.split(","):
        ea, ca = build(name, {})
        eb, cb = build(name, LEADS[a.lead], PATCHES.get(a.lead, contextlib.nullcontext), CONFIGS.get(a.lead))
        first = same_state(ea, eb)
        runs: dict[str, list[tuple[float, float]]] = {"A": [], "B": []}
        for _ in range(a.blocks):
            runs["A"].append(block(ea, a.updates))
            runs["B"].append(block(eb, a.updates))
        identical = first and same_state(ea, eb)
        med = {k: (statistics.median(x[0] for x in v), statistics.median(x[1] for x in v)) for k, v in runs.items()}
        pairs = [b[1] / x[1] for x, b in zip(runs["A"], runs["B"])]
        rate = {k: 1e3 / v[0] for k, v in med.items()}  # updates/s by wall clock (the median block)
        print(
            f"{name:8s} {med['A'][0]:9.2f} {med['B'][0]:9.2f} {med['B'][0] / med['A'][0]:6.3f} {med['A'][1]:7.2f} "
            f"{med['B'][1]:7.2f} {med['B'][1] / med['A'][1]:7.3f} {rate['A']:8.1f} {rate['B']:8.1f} "
            f"{rate['B'] / rate['A']:6.3f}  {'yes' if identical else 'no'}   "
            f"(compile A {ca:.0f} s, B {cb:.0f} s; per-block CPU B/A {min(pairs):.3f}-{max(pairs):.3f}; load "
            f"{os.getloadavg()[0]:.2f})",
            flush=True,
        )
        out[name] = {
            "wall_ms": {k: round(v[0], 3) for k, v in med.items()},
            "cpu_ms": {k: round(v[1], 3) for k, v in med.items()},
            "updates_per_s": {k: round(v, 1) for k, v in rate.items()},
            "cpu_ratio": round(med["B"][1] / med["A"][1], 3),
            "wall_ratio": round(med["B"][0] / med["A"][0], 3),
            "block_cpu_ratios": [round(x, 3) for x in pairs],
            "bit_identical": identical,
            "compile_s": {"A": round(ca, 1), "B": round(cb, 1)},
        }
    out["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    print(f"load at end {out['loadavg_end']}")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
