"""Denormals kept against flushed to zero (dac_ros/numerics.py), side by side in one invocation: the update
time of a trained run's state, restored from its checkpoint, with IEEE gradual underflow and with FTZ/DAZ,
and the same for the freshly initialised algorithm (no denormal: the mode should cost nothing there).

Long runs grow denormals in Adam's moments of dead ReLU units and, under an L2 penalty, in the weights;
each arithmetic operation on one takes a slow path on x86 CPUs. The checkpoint is the evidence, so it is an
argument: any checkpoint directory this project writes (`dac-train --checkpoint-dir`, the study's
`study_state/<task>/<method>_s<seed>/ckpt`). Several directories of one algorithm and task (sac, dac) are
restored as the seeds of one ensemble.

Usage:
    .venv/bin/python benchmarks/speed/bench_denormal.py --checkpoint study_state/Hopper-v5/ddpgfd_s0/ckpt
        [--checkpoint ...] [--updates 100] [--repeats 2] [--threads 1]
Each repeat restores the checkpoint again (a flushed update writes the denormals back as zeros).
Last line: one JSON object (machine, denormal counts, ms per update by state and mode, ratios).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

os.environ["DAC_FLUSH_DENORMAL"] = "0"  # the library leaves the mode alone: each timing sets it explicitly
import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))


def denormal_count(tensors: dict[str, torch.Tensor]) -> dict[str, int]:
    """Denormal float32 values in the networks and optimisers of a checkpoint (replay and demos left out)."""
    tiny = torch.finfo(torch.float32).tiny
    out = {"module": 0, "optim": 0, "values": 0}
    for k, v in tensors.items():
        head = k.split(".", 1)[0]
        if v.dtype != torch.float32 or head not in ("module", "optim"):
            continue
        out[head] += int(((v != 0) & (v.abs() < tiny)).sum())
        out["values"] += v.numel()
    return out


def build(dirs: list[str], compile: bool):
    """The algorithm of the checkpoints' run (E = len(dirs) seeds), filled like bench_throughput's, and a
    function that restores the checkpoints into it."""
    from harness import filled_algorithm, filled_ensemble

    from dac_ros.run.checkpoint import load_checkpoint

    loaded = [load_checkpoint(d) for d in dirs]
    metas = [m for _, m in loaded]
    algos, tasks = {m["algorithm"] for m in metas}, {m["task"] for m in metas}
    if len(algos) != 1 or len(tasks) != 1:
        raise SystemExit(
            f"bench_denormal: the checkpoints are of {sorted(algos)} on {sorted(tasks)}: one "
            "algorithm and task expected"
        )
    name, task = algos.pop(), tasks.pop()
    if len(dirs) == 1:
        algo = filled_algorithm(name, task, compile=compile)
    else:
        algo = filled_ensemble(name, task, len(dirs), compile=compile)

    def restore() -> None:
        for e, (tensors, meta) in enumerate(loaded):
            if len(dirs) == 1:
                algo.load_state_dict(tensors, meta)
            else:
                algo.load_member_state_dict(e, tensors, meta)

    counts = [denormal_count(t) for t, _ in loaded]
    return algo, restore, name, task, counts


def ms_per_update(algo, updates: int, flush: bool) -> float:
    torch.set_flush_denormal(flush)
    for _ in range(3):
        algo.update()
    t = time.perf_counter()
    for _ in range(updates):
        algo.update()
    return (time.perf_counter() - t) / updates * 1e3


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", action="append", required=True, help="a checkpoint directory (repeatable)")
    p.add_argument("--updates", type=int, default=100)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--no-compile", action="store_true", help="eager updates")
    a = p.parse_args()
    from harness import machine

    torch.set_num_threads(a.threads)
    info = machine()
    print(
        f"cpu: {info['cpu']} ({info['cores']} cores; {' '.join(info['extensions'])}); torch {info['torch']}; "
        f"threads {a.threads}; load {info['loadavg']}"
    )
    if not torch.set_flush_denormal(True):
        raise SystemExit("bench_denormal: this CPU has no flush-to-zero mode (torch.set_flush_denormal)")
    torch.set_flush_denormal(False)  # kept while the checkpoints are counted (DAZ would read them as zeros)
    algo, restore, name, task, counts = build(a.checkpoint, compile=not a.no_compile)
    for d, c in zip(a.checkpoint, counts):
        print(f"{d}: {c['module']} denormal values in the networks, {c['optim']} in the optimisers, of {c['values']}")
    fresh, _, _, _, _ = build(a.checkpoint, compile=not a.no_compile)
    times: dict[str, list[float]] = {"trained_kept": [], "trained_flushed": [], "fresh_kept": [], "fresh_flushed": []}
    for _ in range(a.repeats):  # interleaved, so drift in the machine's load hits both modes alike
        for flush in (False, True):
            restore()
            times[f"trained_{'flushed' if flush else 'kept'}"].append(ms_per_update(algo, a.updates, flush))
            times[f"fresh_{'flushed' if flush else 'kept'}"].append(ms_per_update(fresh, a.updates, flush))
    med = {k: round(statistics.median(v), 3) for k, v in times.items()}
    print(f"{name} on {task}, E={len(a.checkpoint)}, ms per update (median of {a.repeats}):")
    for state in ("trained", "fresh"):
        kept, flushed = med[f"{state}_kept"], med[f"{state}_flushed"]
        print(f"  {state:8s} kept {kept:8.2f}  flushed {flushed:8.2f}  kept/flushed {kept / flushed:5.2f}x")
    out = {
        "machine": info,
        "algorithm": name,
        "task": task,
        "seeds": len(a.checkpoint),
        "checkpoints": a.checkpoint,
        "denormals": counts,
        "ms_per_update": med,
        "trained_speedup": round(med["trained_kept"] / med["trained_flushed"], 3),
        "fresh_speedup": round(med["fresh_kept"] / med["fresh_flushed"], 3),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
