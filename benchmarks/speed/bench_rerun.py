#!/usr/bin/env python
"""Cost of Rerun logging: training updates/s of the in-process trainer without and with a RunLogger, in one
invocation. Two trainers with the same config and seed advance in short alternating segments, in A-B-B-A
order (so that a change of machine load hits both alike); updates/s counts every update over the wall
time of the segments after warm-up, evaluations included. On a shared machine that ratio is noisy, so the
time spent inside the RunLogger's entry points is measured directly too (`logger_fraction`: that time over
the logged trainer's wall time). The logger runs at its defaults (learner scalars every 100 updates, robot
every step of one evaluation episode per round and of one training episode in 20) and is the logged
trainer's hook (`InProcessTrainer(run, hooks=[logger])`), so it also draws the sim side.

    python benchmarks/speed/bench_rerun.py [--task Hopper-v5] [--algorithm sac] [--steps 2500] [--sink rrd]

Prints a table and ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: harness.py
from harness import print_machine  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="Hopper-v5")
    p.add_argument("--algorithm", default="sac", help="sac needs no demonstrations; dac gets random ones")
    p.add_argument("--steps", type=int, default=2500)
    p.add_argument("--warmup", type=int, default=500)
    p.add_argument("--segment", type=int, default=50, help="env steps per alternating segment")
    p.add_argument("--hidden", type=int, default=256)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--eval-interval", type=int, default=1000)
    p.add_argument("--eval-episodes", type=int, default=2)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--sink", default="rrd")
    p.add_argument("--learner-every", type=int, default=100)
    a = p.parse_args(argv)

    import torch

    from dac_ros.config import RunConfig
    from dac_ros.run.trainer import InProcessTrainer
    from dac_ros.viz import RunLogger

    torch.set_num_threads(a.threads)
    info = print_machine()
    out = Path(tempfile.mkdtemp(prefix="bench_rerun_"))
    algo = {"warmup_steps": a.warmup, "hidden": (a.hidden, a.hidden), "batch_size": a.batch}
    demos = ""
    if a.algorithm == "dac":
        sys.path.insert(0, str(ROOT / "scripts"))
        from screenshot_viewer import random_demos

        demos = str(random_demos(a.task, out / "demos.npz"))
        algo.update(disc_hidden=(a.hidden, a.hidden), rnd_hidden=(a.hidden, a.hidden), rnd_epochs=20)
    run = RunConfig(
        task=a.task,
        algorithm=a.algorithm,
        seed=0,
        total_steps=a.steps,
        eval_interval=a.eval_interval,
        eval_episodes=a.eval_episodes,
        demos=demos,
        algo=algo,
    )
    logger = RunLogger("bench-rerun", "trainer", sink=a.sink, out_dir=out, learner_every=a.learner_every, quiet=True)
    plain = InProcessTrainer(run)
    logged = InProcessTrainer(run, hooks=[logger])
    inside = [0.0]  # seconds spent in the logger's entry points (the session's hook calls)

    def timed(fn):
        def wrapper(*args, **kwargs):
            t = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                inside[0] += time.perf_counter() - t

        return wrapper

    for name in ("on_learner", "on_episode", "on_evaluation", "on_sim_step", "on_close", "close"):
        setattr(logger, name, timed(getattr(logger, name)))
    trainers = {"without": plain, "with": logged}
    for t in trainers.values():  # warm-up (no updates) is not timed
        t.train(a.warmup)
    wall = {k: 0.0 for k in trainers}
    u0 = {k: t.core.update_steps for k, t in trainers.items()}
    inside[0] = 0.0
    order, i = ["without", "with", "with", "without"], 0
    while any(t.loop.env_step < a.steps or t.loop.evaluating for t in trainers.values()):
        k = order[i % 4]
        i += 1
        t0 = time.perf_counter()
        trainers[k].train(a.segment)
        wall[k] += time.perf_counter() - t0
    t0 = time.perf_counter()
    logged.close()  # the final flush counts for the logged trainer
    logger.close()
    wall["with"] += time.perf_counter() - t0
    ups = {k: (t.core.update_steps - u0[k]) / wall[k] for k, t in trainers.items()}
    same = [e.returns for e in plain.evaluations] == [e.returns for e in logged.evaluations]
    ratio = ups["with"] / ups["without"]
    fraction = inside[0] / wall["with"]
    rrd = logger.rrd_path.stat().st_size if logger.rrd_path else 0
    print(
        f"{a.algorithm} on {a.task}, {plain.core.update_steps - u0['without']} updates each, "
        f"torch threads {a.threads}, sink {a.sink}"
    )
    print(f"  without RunLogger: {ups['without']:8.1f} updates/s")
    print(f"  with RunLogger:    {ups['with']:8.1f} updates/s   (ratio {ratio:.3f}; .rrd {rrd / 1e6:.2f} MB)")
    print(
        f"  time inside RunLogger: {inside[0]:.2f} s of {wall['with']:.1f} s ({100 * fraction:.2f} %, "
        f"{1e3 * inside[0] / max(logged.core.update_steps - u0['with'], 1):.3f} ms per update)"
    )
    print(f"  same evaluation returns with and without logging: {same}")
    print(
        json.dumps(
            {
                "bench": "rerun_logging",
                "machine": info,
                "task": a.task,
                "algorithm": a.algorithm,
                "updates": plain.core.update_steps - u0["without"],
                "sink": a.sink,
                "threads": a.threads,
                "updates_per_s_without": round(ups["without"], 2),
                "updates_per_s_with": round(ups["with"], 2),
                "ratio": round(ratio, 4),
                "logger_s": round(inside[0], 3),
                "logger_fraction": round(fraction, 5),
                "rrd_bytes": rrd,
                "same_returns": same,
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
