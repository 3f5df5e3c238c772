"""What one ensemble layer costs per seed as E grows: a [E, 256, 256] x [E, 256, 256] batched matmul (the
256x256 hidden layer of every network of an E-seed ensemble, batch 256), float32 and bfloat16, per seed,
against E = 4, side by side in one invocation. On 2 threads the seed axis is what the matmul splits across
threads, so an odd E leaves one thread a seed more than the other.

Usage: .venv/bin/python benchmarks/speed/bench_seed_axis.py [--threads 2] [--seeds 1,4,5,6,8] [--repeats 3]
Last line: one JSON object {dtype: {E: microseconds per seed}}.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch


def per_seed_us(e: int, dtype: torch.dtype, n: int = 300) -> float:
    a, b = torch.randn(e, 256, 256, dtype=dtype), torch.randn(e, 256, 256, dtype=dtype)
    for _ in range(20):
        torch.bmm(a, b)
    t = time.perf_counter()
    for _ in range(n):
        torch.bmm(a, b)
    return (time.perf_counter() - t) / n / e * 1e6


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seeds", default="1,4,5,6,8")
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from harness import machine

    print(json.dumps(machine()))
    torch.set_num_threads(a.threads)
    sizes = [int(s) for s in a.seeds.split(",")]
    dtypes = {"float32": torch.float32, "bfloat16": torch.bfloat16}
    best: dict[str, dict[int, float]] = {d: {} for d in dtypes}
    for _ in range(a.repeats):  # interleaved; the best of the repeats
        for name, dt in dtypes.items():
            for e in sizes:
                us = per_seed_us(e, dt)
                best[name][e] = min(best[name].get(e, us), us)
    for name, row in best.items():
        ref = row.get(4, next(iter(row.values())))
        print(f"{name:8s} " + "  ".join(f"E={e} {us:6.1f} us/seed ({us / ref:.2f}x E=4)" for e, us in row.items()))
    print(json.dumps({n: {str(e): round(us, 1) for e, us in row.items()} for n, row in best.items()}))


if __name__ == "__main__":
    main()
