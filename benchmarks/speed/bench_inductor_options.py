"""Compiled update throughput of SAC, DAC and DDPGfD under inductor's options, side by side in one invocation: the
shipped compile (the baseline) against the leads for the float32 update on the CPU: inductor's C++ GEMM templates
(`max_autotune` with the CPP backend, no CUDA graphs) and the C++ wrapper (`cpp_wrapper`). Each configuration runs
in a fresh subprocess (inductor's options are process-global and its cache is keyed by them), pinned to the same
thread count; the CPU model, its extensions and the load average are printed with the table.

Usage: .venv/bin/python benchmarks/speed/bench_inductor_options.py [--algos sac,dac,ddpgfd] [--threads 1]
        [--updates 300]
Prints one line per (algorithm, options) with updates/s (median of --repeats) and the ratio to the baseline;
last line: the figures as one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
OPTIONS = {
    "baseline": {},
    "cpp_gemm": {"max_autotune": True, "max_autotune_gemm_backends": "CPP,ATEN"},
    "cpp_wrapper": {"cpp_wrapper": True},
}
"""torch._inductor.config settings of each configuration ('baseline': the project's compile as shipped)."""


def worker(algo: str, options: str, threads: int, updates: int) -> None:
    """One measurement in this process: set the options, build the algorithm on synthetic data, compile, time."""
    import torch
    import torch._inductor.config as inductor

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from harness import filled_algorithm

    torch.set_num_threads(threads)
    for key, value in OPTIONS[options].items():
        setattr(inductor, key, value)
    a = filled_algorithm(algo, "Hopper-v5", compile=True)
    t0 = time.perf_counter()
    for _ in range(10):
        a.update()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(updates):
        a.update()
    rate = updates / (time.perf_counter() - t0)
    print(json.dumps({"algo": algo, "options": options, "updates_per_s": rate, "compile_s": compile_s}), flush=True)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algos", default="sac,dac,ddpgfd")
    p.add_argument("--options", default=",".join(OPTIONS), help=f"of {', '.join(OPTIONS)}")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--updates", type=int, default=300)
    p.add_argument("--repeats", type=int, default=2, help="runs of each configuration, interleaved")
    p.add_argument("--worker", nargs=2, metavar=("ALGO", "OPTIONS"), help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.worker:
        worker(a.worker[0], a.worker[1], a.threads, a.updates)
        return 0
    sys.path.insert(0, str(ROOT))
    from dac_ros.machine import machine_record

    m = machine_record()
    print(
        f"CPU {m['cpu']} | {' '.join(m['isa'])} | {m['cores']} cores | torch {m['torch']} | threads {a.threads} | "
        f"load {os.getloadavg()[0]:.2f}",
        flush=True,
    )
    runs: dict[tuple[str, str], list[float]] = {}
    compiles: dict[tuple[str, str], list[float]] = {}
    for _ in range(a.repeats):
        for algo in a.algos.split(","):
            for opt in a.options.split(","):
                env = {**os.environ, "OMP_NUM_THREADS": str(a.threads)}
                cmd = [
                    sys.executable,
                    __file__,
                    "--threads",
                    str(a.threads),
                    "--updates",
                    str(a.updates),
                    "--worker",
                    algo,
                    opt,
                ]
                out = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
                line = next((x for x in out.stdout.splitlines() if x.startswith("{")), None)
                if out.returncode != 0 or line is None:
                    print(f"{algo} {opt}: failed: {(out.stderr or out.stdout).strip().splitlines()[-1:]}", flush=True)
                    continue
                rec = json.loads(line)
                runs.setdefault((algo, opt), []).append(rec["updates_per_s"])
                compiles.setdefault((algo, opt), []).append(rec["compile_s"])
    result = {"machine": m, "threads": a.threads, "load_end": os.getloadavg()[0]}
    for (algo, opt), v in runs.items():
        base = runs.get((algo, "baseline"))
        med = statistics.median(v)
        ratio = med / statistics.median(base) if base else float("nan")
        each = " ".join(f"{x:.1f}" for x in v)
        first = max(compiles[(algo, opt)])
        print(
            f"{algo:8s} {opt:12s} {med:8.1f} updates/s  x{ratio:.3f} baseline  runs {each}  (compile <= {first:.0f} s)"
        )
        result[f"{algo}/{opt}"] = {"updates_per_s": round(med, 1), "x_baseline": round(ratio, 3), "compile_s": first}
    print(f"load at end {os.getloadavg()[0]:.2f}")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
