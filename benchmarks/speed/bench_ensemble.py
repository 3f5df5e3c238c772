"""Many seeds in one process (dac_ros/run/ensemble.py, docs/algorithm.md "Many seeds in one process"): per-seed
updates/s of SAC and DAC trained as one vectorised model of E seeds, against E = 1 (the single-seed update,
the way one process per seed trains), side by side in one invocation, Hopper-v5, batch 256, 256x256, the
same thread count. Per-seed updates/s = E x (ensemble updates/s): what E separate runs would each need to
reach to match it.

Usage:
    .venv/bin/python benchmarks/speed/bench_ensemble.py [--seeds 1,4,5,8] [--updates 100] [--threads 2]
Last line: one JSON object {"sac": {E: per-seed updates/s}, "dac": {...}, "machine": ...}.
The measurement is `harness.ensemble_rates`, which bench_throughput.py also calls for its `ensemble` key.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: harness.py
from harness import ensemble_rates, machine  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="Hopper-v5")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seeds", default="1,4,5,8", help="ensemble sizes E")
    p.add_argument("--updates", type=int, default=100, help="per-seed updates timed per size (updates/E steps)")
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    info = machine()
    print(
        f"machine: {info['cpu']}, {info['cores']} cores, extensions {' '.join(info['extensions'])}; "
        f"torch {info['torch']}; load average at start {info['loadavg']}"
    )
    sizes = sorted({1, *(int(x) for x in a.seeds.split(","))})
    res = ensemble_rates(a.task, sizes, a.updates, a.repeats)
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
