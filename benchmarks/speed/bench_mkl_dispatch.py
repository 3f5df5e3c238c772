"""MKL's float32 GEMM kernels as shipped against MKL's kernels by instruction set (`DAC_MKL_DISPATCH=isa`,
dac_ros/mkl.py), at the shapes of the update (batch 256, Hopper-v5's 11/14 inputs, 256-wide hidden layers, 1- and
6-wide heads, the twin critics' batched GEMMs), forward and backward operand layouts, side by side.

Each setting runs in its own interpreter (the dispatch acts on a whole process from its first GEMM), the settings
interleaved round by round so drifting load falls on each alike: `vendor` (MKL as shipped),
`vendor_enable_avx512` (vendor with `MKL_ENABLE_INSTRUCTIONS=AVX512`, MKL's own switch, which only lowers its
ceiling), and `isa`. Each cell is the
best of the rounds of the median thread CPU time per call (one thread: `time.thread_time` counts only this
process's time on the core) or of wall time (more threads).

Usage: .venv/bin/python benchmarks/speed/bench_mkl_dispatch.py [--threads 1] [--rounds 5] [--calls 200]
Prints the CPU and torch, one row per shape (us per call and GFLOP/s per setting, isa's time over vendor's);
last line JSON.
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

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: harness.py

SHAPES = [  # (label, op, operand shapes): torch.mm(a, b) / torch.bmm(a, b) / torch.addmm(bias, a, b)
    ("256x256 @ 256x256", "mm", (256, 256), (256, 256)),
    ("256x256 @ 256x256 (B^T)", "mm_t", (256, 256), (256, 256)),
    ("256x14 @ 14x256", "mm", (256, 14), (14, 256)),
    ("256x11 @ 11x256", "mm", (256, 11), (11, 256)),
    ("256x256 @ 256x1", "mm", (256, 256), (256, 1)),
    ("256x256 @ 256x6", "mm", (256, 256), (256, 6)),
    ("512x256 @ 256x256", "mm", (512, 256), (256, 256)),
    ("2x 256x256 @ 256x256", "bmm", (2, 256, 256), (2, 256, 256)),
    ("2x 256x256 @ 256x1", "bmm", (2, 256, 256), (2, 256, 1)),
    ("2x 256x14 @ 14x256", "bmm", (2, 256, 14), (2, 14, 256)),
    ("1024x1024 @ 1024x1024", "mm", (1024, 1024), (1024, 1024)),
]
SETTINGS = {
    "vendor": {"DAC_MKL_DISPATCH": "vendor"},
    "vendor_enable_avx512": {"DAC_MKL_DISPATCH": "vendor", "MKL_ENABLE_INSTRUCTIONS": "AVX512"},
    "isa": {"DAC_MKL_DISPATCH": "isa"},
}


def flops(op: str, a: tuple, b: tuple) -> int:
    batch = a[0] if op == "bmm" else 1
    m, k = a[-2:]
    return 2 * batch * m * k * b[-1]


def worker(threads: int, calls: int) -> None:
    """One round in this interpreter: us per call of each shape (one JSON line)."""
    import torch

    import dac_ros  # noqa: F401 - DAC_MKL_DISPATCH, before the first GEMM
    from dac_ros.mkl import mode

    torch.set_num_threads(threads)
    clock = time.thread_time if threads == 1 else time.perf_counter
    out = {"mode": mode(), "us": {}}
    for label, op, sa, sb in SHAPES:
        g = torch.Generator().manual_seed(0)
        a, b = torch.randn(sa, generator=g), torch.randn(sb, generator=g)
        if op == "mm_t":
            b = b.t().contiguous().t()  # a transposed operand, as in the backward's W^T
        fn = torch.bmm if op == "bmm" else torch.mm
        n = max(5, calls // 20) if sa[-1] == 1024 else calls
        for _ in range(10):
            fn(a, b)
        times = []
        for _ in range(5):
            t = clock()
            for _ in range(n):
                fn(a, b)
            times.append((clock() - t) / n * 1e6)
        out["us"][label] = statistics.median(times)
    print(json.dumps(out))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--calls", type=int, default=200)
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.worker:
        worker(a.threads, a.calls)
        return 0
    from harness import machine

    m = machine()
    print(
        f"CPU {m['cpu']} | {' '.join(m['extensions'])} | {m['cores']} cores | torch {m['torch']} | threads "
        f"{a.threads} | load {m['loadavg']}",
        flush=True,
    )
    best: dict[str, dict[str, float]] = {s: {} for s in SETTINGS}
    for _ in range(a.rounds):
        for name, env in SETTINGS.items():
            cmd = [sys.executable, __file__, "--worker", "--threads", str(a.threads), "--calls", str(a.calls)]
            run = subprocess.run(cmd, env={**os.environ, **env}, capture_output=True, text=True, check=True)
            r = json.loads(run.stdout.strip().splitlines()[-1])
            want = env["DAC_MKL_DISPATCH"]
            if r["mode"] != want:
                raise SystemExit(f"{name}: the worker ran MKL dispatch {r['mode']!r}, not {want!r}")
            for label, us in r["us"].items():
                best[name][label] = min(best[name].get(label, float("inf")), us)
    names = list(SETTINGS)
    print(f"{'shape':26s} " + " ".join(f"{n[:22]:>22s}" for n in names) + f" {'isa/vendor':>11s}")
    rows = {}
    for label, op, sa, sb in SHAPES:
        f = flops("bmm" if op == "bmm" else "mm", sa, sb)
        cells = [f"{best[n][label]:9.1f} us {f / best[n][label] / 1e3:7.1f}GF" for n in names]
        ratio = best["isa"][label] / best["vendor"][label]
        print(f"{label:26s} " + " ".join(f"{c:>22s}" for c in cells) + f" {ratio:11.3f}")
        rows[label] = {**{n: round(best[n][label], 2) for n in names}, "isa_over_vendor": round(ratio, 3)}
    m["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    print(f"load at end {m['loadavg_end']}")
    print(json.dumps({"machine": m, "threads": a.threads, "rounds": a.rounds, "us_per_call": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
