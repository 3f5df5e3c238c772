#!/usr/bin/env python
"""The off-policy update on a CUDA device (issue 14, item 4): per-seed updates/s of SAC and DAC for E = 1 and
E = 10 seeds in one model, eager, compiled (one graph per update) and compiled as CUDA graphs (`cuda_graphs`,
torch.compile mode "reduce-overhead"), side by side with the host CPU's compiled update in the same invocation.
Hopper-v5's dimensions (11 / 3) and Table 1's networks (2x256, batch 256), random replay and demonstrations,
no simulator (the update alone: what the learner node runs per transition).

Before timing, each CUDA-graph configuration is checked against the compiled one without graphs: the same
updates from the same state must give the same parameters to float rounding (`max_rel_diff`).

    python benchmarks/speed/bench_gpu.py [--updates 200] [--seeds 1,10] [--algorithms sac,dac] [--modes ...]
        [--cpu-threads 16] [--out DIR]

One line per configuration as it finishes (and `bench_gpu.json` in --out, rewritten after each, so a run cut
short keeps what it measured); the last line is one JSON object. Runs on the CPU alone too (no GPU: the CUDA
configurations are skipped, said so), which is how it is checked where no GPU is lent.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
import traceback
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

OBS, ACT = 11, 3  # Hopper-v5
MODES = {
    "cuda/cudagraphs": ("cuda", {"compile": True, "cuda_graphs": True}),
    "cuda/compiled": ("cuda", {"compile": True, "cuda_graphs": False}),
    "cuda/eager": ("cuda", {"compile": False}),
    "cpu/compiled": ("cpu", {"compile": True}),
}


def build(name: str, seeds: int, device: str, overrides: dict):
    """`name` with Table 1's Hopper-v5 config on `device`, seeds 0..E-1, each with 5000 random transitions
    (DAC: 2000 random demonstrations, one RND epoch)."""
    from dac_ros.algos import ALGORITHMS
    from dac_ros.config import config_for
    from dac_ros.envs import EnvSpec
    from dac_ros.types import Demonstrations

    spec = EnvSpec(OBS, ACT, -np.ones(ACT), np.ones(ACT), "Hopper-v5")
    extra = {"rnd_epochs": 1} if name == "dac" else {}
    cfg = config_for(name, "Hopper-v5", {"warmup_steps": 0, "device": device, **extra, **overrides})
    algo = ALGORITHMS[name](spec, cfg, seeds=list(range(seeds)))
    for e in range(seeds):
        rng = np.random.default_rng(e)
        if algo.uses_demonstrations:
            n = 2000
            demos = Demonstrations(
                rng.normal(size=(n, OBS)).astype(np.float32),
                rng.uniform(-1, 1, (n, ACT)).astype(np.float32),
                rng.normal(size=(n, OBS)).astype(np.float32),
                np.zeros(n, np.float32),
                np.zeros(n, np.float32),
                np.repeat(np.arange(20), n // 20),
                {},
            )
            algo.set_demonstrations(demos, member=e) if seeds > 1 else algo.set_demonstrations(demos)
        for _ in range(5000):
            algo.replays[e].add(
                rng.normal(size=OBS),
                rng.uniform(-1, 1, ACT),
                float(rng.normal()),
                rng.normal(size=OBS),
                bool(rng.random() < 0.01),
            )
    return algo


def sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def parameters(algo) -> list[torch.Tensor]:
    return [p.detach().float().cpu().clone() for m in algo.modules().values() for p in m.parameters()]


def measure(name: str, seeds: int, mode: str, updates: int) -> dict:
    device, overrides = MODES[mode]
    algo = build(name, seeds, device, overrides)
    t = time.perf_counter()
    for _ in range(3):  # the compile (and the CUDA graphs' recording) happen here
        algo.update()
    sync(device)
    warm = time.perf_counter() - t
    row = {"algorithm": name, "seeds": seeds, "mode": mode, "warmup_s": round(warm, 1)}
    fn = getattr(algo.update, "fn", None)
    row["cudagraphs"] = bool(getattr(fn, "cudagraphs", False))
    t = time.perf_counter()
    for _ in range(updates):
        stats = algo.update()
    sync(device)
    dt = time.perf_counter() - t
    row["updates_per_s"] = round(updates / dt, 1)
    row["per_seed_updates_per_s"] = round(seeds * updates / dt, 1)
    row["finite"] = bool(all(torch.isfinite(v).all() for v in stats.values() if torch.is_tensor(v)))
    return row


def agreement(name: str, seeds: int, updates: int = 20) -> float:
    """Largest relative parameter difference between CUDA graphs and compiled-without-graphs after `updates`
    updates from the same state (same seeds, same draws)."""
    a = build(name, seeds, "cuda", MODES["cuda/cudagraphs"][1])
    b = build(name, seeds, "cuda", MODES["cuda/compiled"][1])
    for _ in range(updates):
        a.update()
        b.update()
    sync("cuda")
    worst = 0.0
    for p, q in zip(parameters(a), parameters(b)):
        worst = max(worst, float(((p - q).abs() / (q.abs() + 1e-6)).max()))
    return worst


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--updates", type=int, default=200)
    p.add_argument("--seeds", default="1,10")
    p.add_argument("--algorithms", default="sac,dac")
    p.add_argument("--modes", default=",".join(MODES))
    p.add_argument("--cpu-threads", type=int, default=0, help="torch threads of the CPU baseline (0: all cores)")
    p.add_argument("--out", default=os.environ.get("OUT", ""), help="folder for bench_gpu.json ($OUT by default)")
    a = p.parse_args(argv)
    torch.set_num_threads(a.cpu_threads or os.cpu_count() or 1)
    cuda = torch.cuda.is_available()
    info = {
        "torch": torch.__version__,
        "python": platform.python_version(),
        "cpu_cores": os.cpu_count(),
        "gpu": torch.cuda.get_device_name(0) if cuda else None,
        "cuda": torch.version.cuda,
        "cpu_threads": torch.get_num_threads(),
    }
    print(f"machine: {json.dumps(info)}", flush=True)
    rows: list[dict] = []
    result = {"machine": info, "rows": rows}

    def save() -> None:
        if a.out:
            Path(a.out).mkdir(parents=True, exist_ok=True)
            (Path(a.out) / "bench_gpu.json").write_text(json.dumps(result, indent=1) + "\n")

    names, sizes = a.algorithms.split(","), [int(s) for s in a.seeds.split(",")]
    if cuda:
        for name in names:
            for e in sizes:
                try:
                    rel = agreement(name, e)
                    rows.append({"algorithm": name, "seeds": e, "check": "cudagraphs vs compiled", "max_rel_diff": rel})
                except Exception as ex:  # noqa: BLE001 - reported, and the timings go on
                    rows.append(
                        {
                            "algorithm": name,
                            "seeds": e,
                            "check": "cudagraphs vs compiled",
                            "error": f"{type(ex).__name__}: {ex}"[:2000],
                        }
                    )
                    traceback.print_exc()
                print(json.dumps(rows[-1]), flush=True)
                save()
    for mode in a.modes.split(","):
        if mode.startswith("cuda") and not cuda:
            print(f"{mode}: skipped (no CUDA device)", flush=True)
            continue
        for name in names:
            for e in sizes:
                try:
                    rows.append(measure(name, e, mode, a.updates))
                except Exception as ex:  # noqa: BLE001 - reported, and the other configurations go on
                    rows.append(
                        {"algorithm": name, "seeds": e, "mode": mode, "error": f"{type(ex).__name__}: {ex}"[:2000]}
                    )
                    traceback.print_exc()
                print(json.dumps(rows[-1]), flush=True)
                save()
    base = {
        (r["algorithm"], r["seeds"]): r.get("per_seed_updates_per_s") for r in rows if r.get("mode") == "cpu/compiled"
    }
    for r in rows:
        b = base.get((r.get("algorithm"), r.get("seeds")))
        if b and r.get("per_seed_updates_per_s"):
            r["x_cpu_compiled"] = round(r["per_seed_updates_per_s"] / b, 2)
    save()
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
