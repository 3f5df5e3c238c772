"""Resident memory of the replay buffers (algos/common/replay.py, algos/common/prioritized.py), side by side in one
invocation: storage left untouched until a row is written (torch.empty, the code's) against storage touched
at construction (the baseline: torch.zeros, as before 2026-12-18, emulated by filling every field once).

Each case runs in a fresh subprocess and reports the growth of its resident set size (Linux /proc/self/statm)
after building the replay and after writing `--rows` transitions. The default is the study's setting:
capacity 1,000,000 (config.AlgoConfig.replay_size), 200,000 rows (the study's budget), Humanoid-v5's
dimensions (obs 348, action 17).

Usage:
    .venv/bin/python benchmarks/speed/bench_replay_memory.py [--capacity 1000000] [--rows 200000]
        [--obs-dim 348] [--act-dim 17]
Last line: one JSON object (machine, MiB per kind and storage, ratios).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

KINDS = ("uniform", "scored", "prioritized")
"""ReplayBuffer (SAC), ScoredReplay (DAC), PrioritizedReplay (DDPGfD)."""


def rss_mib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def child(kind: str, touched: bool, capacity: int, rows: int, obs_dim: int, act_dim: int) -> dict:
    """One case, in this process: RSS growth after construction and after `rows` adds (MiB)."""
    import numpy as np
    import torch

    from dac_ros.algos.common.prioritized import PrioritizedReplay
    from dac_ros.algos.common.replay import ReplayBuffer, ScoredReplay

    torch.set_num_threads(1)
    base = rss_mib()
    if kind == "prioritized":
        replay = PrioritizedReplay(obs_dim, act_dim, capacity)
    else:
        replay = (ScoredReplay if kind == "scored" else ReplayBuffer)(obs_dim, act_dim, capacity)
    if touched:  # the baseline: what torch.zeros did at construction
        for name in replay.FIELDS:
            getattr(replay, name).fill_(0.0)
    built = rss_mib()
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((1000, obs_dim)).astype(np.float32)
    act = rng.standard_normal((1000, act_dim)).astype(np.float32)
    for i in range(rows):
        o, a = obs[i % 1000], act[i % 1000]
        if kind == "prioritized":
            replay.add(o, a, 0.0, o, False, 0.0, o, False, 0.99)
        else:
            replay.add(o, a, 0.0, o, False)
    return {"built_mib": round(built - base, 1), "filled_mib": round(rss_mib() - base, 1)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--capacity", type=int, default=1_000_000)
    p.add_argument("--rows", type=int, default=200_000)
    p.add_argument("--obs-dim", type=int, default=348)
    p.add_argument("--act-dim", type=int, default=17)
    p.add_argument("--child", nargs=2, metavar=("KIND", "TOUCHED"), help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.child:
        print(json.dumps(child(a.child[0], a.child[1] == "1", a.capacity, a.rows, a.obs_dim, a.act_dim)))
        return
    if not Path("/proc/self/statm").exists():
        raise SystemExit("bench_replay_memory: needs Linux /proc/self/statm to read the resident set size")
    from harness import machine

    info = machine()
    print(f"machine: {info['cpu']}, {info['cores']} cores; torch {info['torch']}; load average {info['loadavg']}")
    print(
        f"replay capacity {a.capacity:,}, {a.rows:,} rows written, obs {a.obs_dim}, action {a.act_dim}; "
        f"RSS growth in MiB (fresh process per case)"
    )
    print(f"{'':12s} {'touched: built':>15s} {'filled':>8s}   {'untouched: built':>17s} {'filled':>8s}   filled ratio")
    out: dict = {"machine": info, "capacity": a.capacity, "rows": a.rows, "obs_dim": a.obs_dim, "act_dim": a.act_dim}
    for kind in KINDS:
        res = {}
        for touched in (True, False):
            cmd = [
                sys.executable,
                __file__,
                "--child",
                kind,
                "1" if touched else "0",
                "--capacity",
                str(a.capacity),
                "--rows",
                str(a.rows),
                "--obs-dim",
                str(a.obs_dim),
                "--act-dim",
                str(a.act_dim),
            ]
            done = subprocess.run(cmd, capture_output=True, text=True, check=True, cwd=ROOT)
            res["touched" if touched else "untouched"] = json.loads(done.stdout.strip().splitlines()[-1])
        t, u = res["touched"], res["untouched"]
        ratio = u["filled_mib"] / t["filled_mib"] if t["filled_mib"] > 0 else float("nan")
        print(
            f"{kind:12s} {t['built_mib']:15.1f} {t['filled_mib']:8.1f}   {u['built_mib']:17.1f} "
            f"{u['filled_mib']:8.1f}   {ratio:.3f}"
        )
        out[kind] = {**res, "filled_ratio": round(ratio, 3)}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
