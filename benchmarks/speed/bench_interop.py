"""Would inter-op parallelism speed up a SAC update on 2 cores? Side by side in one invocation:

- `sequential`: this project's `SAC.update` as shipped, 2 intra-op threads (the baseline);
- `one_thread`: the same update on 1 intra-op thread (how well the small products scale to 2 threads);
- `two_lanes`: the critic loss and the policy loss computed at once on two Python threads, 1 intra-op
  thread each, both from the parameters before the step (the ordering of the original SAC code, where
  all losses come from one snapshot), gradients by `torch.autograd.grad` so the lanes share no `.grad`.

The two-lane variant exists only here: it is the experiment behind a design decision (benchmarks/README.md),
not a code path of the library. Synthetic Hopper-sized batches (11/3), batch 256, 2x256.

Usage:
    .venv/bin/python benchmarks/speed/bench_interop.py [--updates 300] [--repeats 3]
Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import torch

from dac_ros.algos.common.networks import polyak_update
from dac_ros.algos.sac import SAC
from dac_ros.config import SACConfig
from dac_ros.envs import EnvSpec
from dac_ros.types import Batch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: harness.py
from harness import print_machine  # noqa: E402

OBS, ACT, B = 11, 3, 256


def batches(n: int, seed: int = 0) -> list[Batch]:
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(n):
        out.append(
            Batch(
                torch.randn(B, OBS, generator=g),
                torch.rand(B, ACT, generator=g) * 2 - 1,
                torch.randn(B, generator=g),
                torch.randn(B, OBS, generator=g),
                torch.zeros(B),
            )
        )
    return out


def two_lane_update(alg: SAC, pool: ThreadPoolExecutor, gens: tuple[torch.Generator, torch.Generator]):
    """SAC with the critic and the policy losses evaluated concurrently from one parameter snapshot."""
    cfg = alg.cfg
    q_params, pi_params = list(alg.qf.parameters()), list(alg.policy.parameters())

    def step(d: Batch) -> None:
        alpha = alg.log_alpha.detach().exp()

        def critic():
            with torch.no_grad():
                next_a, next_logp = alg.policy(d.next_obs, generator=gens[0])
                target = alg.qf_target(d.next_obs, next_a).min(0).values - alpha * next_logp
                y = d.rewards + (1.0 - d.dones) * cfg.gamma * target
            loss = 0.5 * (alg.qf(d.obs, d.actions) - y).pow(2).mean(1).sum()
            return torch.autograd.grad(loss, q_params)

        def actor():
            pi, logp = alg.policy(d.obs, generator=gens[1])
            loss = (alpha * logp - alg.qf(d.obs, pi).min(0).values).mean()
            return torch.autograd.grad(loss, pi_params), logp.detach()

        fq, fp = pool.submit(critic), pool.submit(actor)
        q_grads, (pi_grads, logp) = fq.result(), fp.result()
        for p, g in zip(q_params, q_grads):
            p.grad = g
        for p, g in zip(pi_params, pi_grads):
            p.grad = g
        alg.q_optimizer.step()
        alg.policy_optimizer.step()
        alpha_loss = -(alg.log_alpha * (logp + alg.target_entropy)).mean()
        alg.alpha_optimizer.zero_grad(set_to_none=True)
        alpha_loss.backward()
        alg.alpha_optimizer.step()
        polyak_update(alg.qf_target, alg.qf, cfg.tau)

    return step


def rate(mode: str, updates: int, data: list[Batch], pool: ThreadPoolExecutor) -> float:
    torch.set_num_threads({"sequential": 2, "one_thread": 1, "two_lanes": 1}[mode])
    alg = SAC(EnvSpec(OBS, ACT, [-1.0] * ACT, [1.0] * ACT), SACConfig(), seed=0)
    gens = (torch.Generator().manual_seed(1), torch.Generator().manual_seed(2))
    update = alg.update if mode != "two_lanes" else two_lane_update(alg, pool, gens)
    for i in range(30):  # warm-up
        update(data[i % len(data)])
    t = time.perf_counter()
    for i in range(updates):
        update(data[i % len(data)])
    return updates / (time.perf_counter() - t)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--updates", type=int, default=300)
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args()
    info = print_machine()
    data = batches(20)
    modes = ["sequential", "one_thread", "two_lanes"]
    runs: dict[str, list[float]] = {m: [] for m in modes}
    with ThreadPoolExecutor(2) as pool:
        for _ in range(a.repeats):  # interleaved, so drifting load hits every mode alike
            for m in modes:
                runs[m].append(rate(m, a.updates, data, pool))
    med = {m: statistics.median(v) for m, v in runs.items()}
    print(f"{'mode':<12}{'updates/s':>11}{'x sequential':>14}")
    for m in modes:
        print(f"{m:<12}{med[m]:>11.1f}{med[m] / med['sequential']:>14.2f}")
    print(
        json.dumps(
            {
                "updates_per_s": {m: round(v, 2) for m, v in med.items()},
                "ratio_to_sequential": {m: round(med[m] / med["sequential"], 3) for m in modes},
                "runs": {m: [round(x, 2) for x in v] for m, v in runs.items()},
                "machine": info,
            }
        )
    )


if __name__ == "__main__":
    main()
