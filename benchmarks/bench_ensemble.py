"""Many seeds in one process (dac_ros/run/ensemble.py, docs/algorithm.md "Many seeds in one process"): per-seed
updates/s of SAC and DAC trained as one vectorised model of E seeds, against E = 1 (the single-seed update,
the way one process per seed trains), side by side in one invocation, Hopper-v5, batch 256, 256x256, the
same thread count. Per-seed updates/s = E x (ensemble updates/s): what E separate runs would each need to
reach to match it.

Usage:
    .venv/bin/python benchmarks/bench_ensemble.py [--seeds 1,4,5,8] [--updates 100] [--threads 2]
Last line: one JSON object {"sac": {E: per-seed updates/s}, "dac": {...}, "machine": ...}.
bench_throughput.py calls `measure` for its `ensemble` key.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))


def filled_ensemble(name: str, task: str, n_seeds: int, **overrides):
    """`name` on `task` for seeds 0..E-1, each seed's replay holding 2000 random transitions (DAC: random
    demonstrations, one RND epoch per seed), not yet updated; `overrides`: config fields (compile, precision)."""
    from bench_throughput import fill

    from dac_ros.algos import ALGORITHMS
    from dac_ros.config import config_for
    from dac_ros.envs import env_spec
    from dac_ros.run.ensemble import SeedView

    cfg = config_for(name, task, {"warmup_steps": 0, "device": "cpu", **overrides})
    if hasattr(cfg, "rnd_epochs"):
        cfg.rnd_epochs = 1
    algo = ALGORITHMS[name](env_spec(task), cfg, seed=0, seeds=list(range(n_seeds)))
    rng = np.random.default_rng(0)
    for v in [SeedView(algo, e) for e in range(n_seeds)] if n_seeds > 1 else [algo]:
        fill(v, algo.uses_demonstrations, task, rng)
    return algo


def per_seed_rate(name: str, task: str, n_seeds: int, updates: int, **overrides) -> float:
    algo = filled_ensemble(name, task, n_seeds, **overrides)
    for _ in range(5):  # compile=true: the first compiles (announced with its time)
        algo.update()
    t = time.perf_counter()
    for _ in range(updates):
        algo.update()
    return n_seeds * updates / (time.perf_counter() - t)


MODES = {
    "": {"compile": False},
    "/compiled": {"compile": True},
    "/bf16": {"precision": "bf16", "compile": False},
    "/bf16+compiled": {"compile": True, "precision": "bf16"},
}
"""Label suffix -> config overrides of the modes measure() can time ("" is eager float32)."""


def measure(task: str, sizes: list[int], updates: int, repeats: int, names=("sac", "dac"), modes=("",)) -> dict:
    """Median per-seed updates/s by algorithm (+ mode suffix, MODES) and E (interleaved repeats)."""
    runs = {n + m: {e: [] for e in sizes} for n in names for m in modes}
    for _ in range(repeats):
        for n in names:
            for m in modes:
                for e in sizes:
                    runs[n + m][e].append(per_seed_rate(n, task, e, max(10, updates // e), **MODES[m]))
    return {n: {e: round(statistics.median(v), 1) for e, v in by.items()} for n, by in runs.items()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="Hopper-v5")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seeds", default="1,4,5,8", help="ensemble sizes E")
    p.add_argument("--updates", type=int, default=100, help="per-seed updates timed per size (updates/E steps)")
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    from bench_throughput import machine

    info = machine()
    print(
        f"machine: {info['cpu']}, {info['cores']} cores, extensions {' '.join(info['extensions'])}; "
        f"torch {info['torch']}; load average at start {info['loadavg']}"
    )
    sizes = sorted({1, *(int(x) for x in a.seeds.split(","))})
    res = measure(a.task, sizes, a.updates, a.repeats)
    info["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    print(
        f"per-seed updates/s, {a.task}, batch 256, 256x256, {a.threads} threads, median of {a.repeats}; "
        f"load average at end {info['loadavg_end']}"
    )
    print(f"{'':6s}" + "".join(f"{f'E={e}':>16s}" for e in sizes))
    for n, by in res.items():
        print(f"{n:6s}" + "".join(f"{by[e]:9.1f} ({by[e] / by[1]:4.2f}x)" for e in sizes))
    print(json.dumps({**res, "task": a.task, "threads": a.threads, "machine": info}))


if __name__ == "__main__":
    main()
