"""updates/s of SAC, DAC and DDPGfD with `compile=false` (eager) against `compile=true` (each update one
compiled graph, dac_ros/algos/common/compiled.py), side by side in one invocation: bench_throughput.py's measurement
(Hopper-v5, batch 256, 2x256, filled replay, 10 updates of warm-up, the compile announced with its time)
without the SB3/SBX baselines, interleaved over the repeats, the median printed with the load average.

Usage: .venv/bin/python benchmarks/speed/bench_compile.py [--threads 1] [--updates 200] [--repeats 2] [--algos sac,dac]
Last line: one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: harness.py
from harness import machine, print_paired, update_rate  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="Hopper-v5")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--updates", type=int, default=200)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--algos", default="sac,dac,ddpgfd")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    from dac_ros.algos.common.compiled import compile_available

    if compile_available():
        raise SystemExit(f"torch.compile unavailable ({compile_available()}): nothing to compare")
    info = machine()
    print(
        f"machine: {info['cpu']}, {info['cores']} cores; torch {info['torch']}; {a.threads} thread(s); "
        f"load average at start {info['loadavg']}",
        flush=True,
    )
    names = [n for n in a.algos.split(",") if n]
    runs: dict[str, list[float]] = {f"{n}/{m}": [] for n in names for m in ("eager", "compiled")}
    for _ in range(a.repeats):  # interleaved, so drifting load hits both modes alike
        for n in names:
            for m in ("eager", "compiled"):
                r = update_rate(n, a.task, a.updates, compile=m == "compiled")["updates_per_s"]
                runs[f"{n}/{m}"].append(r)
                print(f"  {n}/{m}: {r:.1f} updates/s", flush=True)
    out = {"task": a.task, "threads": a.threads, "updates": a.updates, "repeats": a.repeats, "machine": info}
    out.update(print_paired(runs, lambda k: f"{k.split('/')[0]}/eager", "updates/s", "x_eager"))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
