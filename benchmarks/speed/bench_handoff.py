#!/usr/bin/env python
"""Cost of the in-process policy hand-off after every update (W = 1): the learner packs one seed's policy into
a (layout, float32 blob) pair and the actor loads it. Two paths, timed interleaved in one invocation:

- `skeleton` (the baseline, the code before this benchmark): the seed's slice copied into a single-seed module
  with load_state_dict, packed with pack_module; the actor parses the layout JSON, checks it, builds a
  state dict and calls load_state_dict.
- `direct` (the current code): the seed's slices straight into the blob (Algorithm.member_policy_state), and
  unpack_into, which checks a layout once per module and copies in place.

Both produce the same bytes (tests/test_ensemble.py, test_member_policy_blob_is_the_skeletons_exactly).

    python benchmarks/speed/bench_handoff.py [--algorithm sac] [--seeds 3] [--obs 11] [--act 3] [--hidden 256]
        [--rounds 5] [--calls 300] [--threads 1]

Prints the machine, per path the microseconds per hand-off (median over rounds, per seed), the ratio, and ends
with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def skeleton_unpack(module: torch.nn.Module, layout: str, data: np.ndarray) -> None:
    """The actor's load before: parse and check the layout every time, then load_state_dict."""
    spec = json.loads(layout)
    own = module.state_dict()
    names = [t["name"] for t in spec["tensors"]]
    assert names == list(own)
    data = np.asarray(data, dtype=np.float32).reshape(-1)
    assert data.size == sum(v.numel() for v in own.values()) and np.isfinite(data).all()
    flat, offset, new_state = torch.from_numpy(data.copy()), 0, {}
    for t in spec["tensors"]:
        shape = tuple(t["shape"])
        n = int(np.prod(shape)) if shape else 1
        new_state[t["name"]] = flat[offset : offset + n].reshape(shape).to(own[t["name"]].dtype)
        offset += n
    module.load_state_dict(new_state)


def main(argv: list[str] | None = None) -> int:
    from harness import machine

    from dac_ros.algos import ALGORITHMS
    from dac_ros.config import config_for
    from dac_ros.envs import EnvSpec
    from dac_ros.weights import pack_module, unpack_into

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--algorithm", default="sac", choices=("sac", "dac"))
    p.add_argument("--seeds", type=int, default=3, help="E: the ensemble whose seed 0 hands off (1: no ensemble)")
    p.add_argument("--obs", type=int, default=11)
    p.add_argument("--act", type=int, default=3)
    p.add_argument("--hidden", type=int, default=256)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--calls", type=int, default=300, help="hand-offs per path per round")
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    spec = EnvSpec(a.obs, a.act, -np.ones(a.act), np.ones(a.act))
    cfg = config_for(a.algorithm, "Hopper-v5", {"hidden": [a.hidden, a.hidden], "device": "cpu"})
    algo = ALGORITHMS[a.algorithm](spec, cfg, seeds=list(range(a.seeds)))
    arch = algo.policy_arch()
    actor_a, actor_b = (
        algo.member_module("policy", 0).__class__(a.obs, a.act, (a.hidden, a.hidden), spec.action_low, spec.action_high)
        for _ in range(2)
    )

    def skeleton() -> None:
        layout, data = (
            pack_module(algo.member_module("policy", 0), arch) if a.seeds > 1 else pack_module(algo.policy, arch)
        )
        skeleton_unpack(actor_a, layout, data)

    def direct() -> None:
        layout, data = algo.member_policy_state(0)
        unpack_into(actor_b, arch, layout, data)

    paths = {"skeleton": skeleton, "direct": direct}
    for fn in paths.values():  # warm-up (the direct path's one layout check included)
        for _ in range(20):
            fn()
    assert all(torch.equal(x, y) for x, y in zip(actor_a.state_dict().values(), actor_b.state_dict().values()))
    times: dict[str, list[float]] = {k: [] for k in paths}
    for r in range(a.rounds):  # A-B then B-A: a change of load hits both alike
        for name in list(paths) if r % 2 == 0 else list(paths)[::-1]:
            t = time.perf_counter()
            for _ in range(a.calls):
                paths[name]()
            times[name].append((time.perf_counter() - t) / a.calls * 1e6)
    info = machine()
    print(
        f"machine: {info['cpu']} ({info['cores']} cores; {', '.join(info['extensions'])}); load {info['loadavg']}; "
        f"torch {info['torch']}, {a.threads} thread(s)"
    )
    print(
        f"{a.algorithm} policy, hidden {a.hidden}, obs {a.obs}, act {a.act}, ensemble E={a.seeds}: "
        f"{a.rounds} rounds x {a.calls} hand-offs per path"
    )
    med = {k: statistics.median(v) for k, v in times.items()}
    for k, v in times.items():
        print(f"  {k:9s} {med[k]:8.1f} us per hand-off (rounds {min(v):.1f}-{max(v):.1f})")
    ratio = med["skeleton"] / med["direct"]
    print(f"  direct is {ratio:.2f}x faster than skeleton")
    print(
        json.dumps(
            {
                "machine": info,
                "algorithm": a.algorithm,
                "seeds": a.seeds,
                "hidden": a.hidden,
                "us_per_handoff": {k: round(v, 1) for k, v in med.items()},
                "speedup": round(ratio, 2),
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
