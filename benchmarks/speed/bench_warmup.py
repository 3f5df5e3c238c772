"""Compile time at start-up (`Algorithm.warm_up`, compile=true) with inductor's cache cold and warm, side by side
in one invocation: two processes in turn on one fresh TORCHINDUCTOR_CACHE_DIR, each warming up SAC, DAC and
DDPGfD on Hopper-v5 (batch 256, 2x256) as bench_throughput.py builds them. The first process compiles from
nothing; the second finds the kernels cached. Each process's first warm-up also pays torch.compile's one-off
probe and imports (`compiled.compile_available`).

Usage: .venv/bin/python benchmarks/speed/bench_warmup.py [--threads 1] [--algos sac,dac,ddpgfd]
Last line: one JSON object {algo: {cold_s, warm_s}}.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def worker(algos: list[str], threads: int) -> None:
    import torch

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from harness import filled_algorithm

    torch.set_num_threads(threads)
    out = {}
    for name in algos:
        algo = filled_algorithm(name, "Hopper-v5", compile=True)
        out[name] = algo.warm_up()
    print(json.dumps(out), flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--algos", default="sac,dac,ddpgfd")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args()
    algos = a.algos.split(",")
    if a.worker:
        return worker(algos, a.threads)
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from harness import machine

    print(json.dumps(machine()))
    cache = tempfile.mkdtemp(prefix="inductor_cache_")
    env = dict(os.environ, TORCHINDUCTOR_CACHE_DIR=cache, PYTHONPATH=str(ROOT))
    runs = {}
    for label in ("cold", "warm"):
        t = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, __file__, "--worker", "--threads", str(a.threads), "--algos", a.algos],
            env=env,
            capture_output=True,
            text=True,
            check=True,
        )
        runs[label] = json.loads(proc.stdout.strip().splitlines()[-1])
        print(
            f"{label}: process {time.perf_counter() - t:.1f} s; warm-up "
            + ", ".join(f"{n} {s:.1f} s" for n, s in runs[label].items()),
            flush=True,
        )
    result = {n: {"cold_s": round(runs["cold"][n], 2), "warm_s": round(runs["warm"][n], 2)} for n in algos}
    for n, r in result.items():
        ratio = r["cold_s"] / r["warm_s"]
        print(f"{n:7s} cold {r['cold_s']:6.1f} s   warm {r['warm_s']:6.1f} s   cold/warm {ratio:.1f}x")
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
