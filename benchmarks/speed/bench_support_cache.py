"""DAC's training step (one transition stored, then one update) with Eq. 15's support indicator read from the
replay's stored scores (the shipped update: each state scored once, `DAC.sample_scored`) against the same step
computing it for the whole batch in every update (the update before the scores were stored), eager and
compiled, interleaved over the repeats, side by side in one invocation. Hopper-v5, batch 256, 2x256, a replay
of 2000 random transitions to start with; the timed loop stores a new transition before each update, so the
stored path pays for scoring it.

Usage: .venv/bin/python benchmarks/speed/bench_support_cache.py [--threads 1] [--steps 200] [--repeats 3]
Last line: one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: harness.py
from harness import fill, machine, print_paired, random_transition  # noqa: E402

from dac_ros.algos.common.compiled import call  # noqa: E402
from dac_ros.algos.dac import DAC  # noqa: E402


class BatchSupportDAC(DAC):
    """The baseline: Eq. 15 of every sampled batch's states, in the compiled graph (compile=true) or eagerly."""

    def batch_and_support(self, batch, nstep=None):
        data = batch if batch is not None else self.sample()
        return data, (None if self.cfg.compile else self.support_indicator(data.obs)), nstep

    def graph_step(self, nets, extra, opts, inputs):
        if inputs["ind"] is None:
            inputs = {**inputs, "ind": call(self.support, nets["support"], inputs["data"].obs, self.support_mu)}
        return super().graph_step(nets, extra, opts, inputs)


def step_rate(cls, task: str, steps: int, compile: bool) -> float:
    """Training steps per second (observe one transition, then one update) of `cls` on `task`."""
    from dac_ros.config import config_for
    from dac_ros.envs import env_spec

    spec = env_spec(task)
    cfg = config_for("dac", task, {"warmup_steps": 0, "device": "cpu", "compile": compile})
    cfg.rnd_epochs = 1
    algo = cls(spec, cfg, seed=0)
    rng = np.random.default_rng(0)
    fill(algo, True, task, rng)

    def observe(i: int) -> None:
        algo.observe(random_transition(i, task, rng))

    for i in range(10):  # the first update compiles (announced) and scores the 2000 rows of the fill
        observe(2000 + i)
        algo.update()
    t = time.perf_counter()
    for i in range(steps):
        observe(2010 + i)
        algo.update()
    return steps / (time.perf_counter() - t)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="Hopper-v5")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    info = machine()
    print(
        f"machine: {info['cpu']}, {info['cores']} cores; torch {info['torch']}; {a.threads} thread(s); "
        f"load average at start {info['loadavg']}",
        flush=True,
    )
    kinds = {"batch": BatchSupportDAC, "stored": DAC}
    runs: dict[str, list[float]] = {f"{m}/{k}": [] for m in ("eager", "compiled") for k in kinds}
    for _ in range(a.repeats):  # interleaved, so drifting load hits both alike
        for m in ("eager", "compiled"):
            for k, cls in kinds.items():
                r = step_rate(cls, a.task, a.steps, m == "compiled")
                runs[f"{m}/{k}"].append(r)
                print(f"  {m}/{k}: {r:.1f} steps/s", flush=True)
    out = {"task": a.task, "threads": a.threads, "steps": a.steps, "repeats": a.repeats, "machine": info}
    out.update(print_paired(runs, lambda k: f"{k.split('/')[0]}/batch", "steps/s", "x_batch"))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
