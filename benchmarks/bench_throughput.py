"""Learner throughput: updates/s of this project's DAC and SAC against Stable-Baselines3's SAC on the same
task (batch 256, 256x256 networks, same thread count), and env steps/s of the in-process trainer with one
update per step, measured side by side in one invocation and printed as ratios. Each figure is also a
fraction of the FLOP roofline: FLOPs per update (counted by torch's FlopCounterMode) times updates/s over
the matmul peak measured in the same run.

Usage:
    .venv/bin/python benchmarks/bench_throughput.py [--task Hopper-v5] [--threads 2] [--updates 300]
Stable-Baselines3 is installed into the venv for this benchmark only (pinned below) when missing.
Last line: one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

SB3 = "stable-baselines3==2.9.2"


def matmul_peak(threads: int) -> float:
    """Best FLOP/s of a 1024^2 float32 matmul (the roofline's compute ceiling)."""
    a, b = torch.randn(1024, 1024), torch.randn(1024, 1024)
    for _ in range(3):
        a @ b
    best = 0.0
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(10):
            a @ b
        best = max(best, 10 * 2 * 1024**3 / (time.perf_counter() - t))
    return best


OFF_POLICY = ("sac", "dac", "ddpgfd")
"""Algorithms with one gradient update per environment step (updates/s measured on a filled replay)."""


def ours(name: str, task: str, updates: int) -> dict:
    """updates/s and FLOPs per update (off-policy algorithms) and in-process trainer env steps/s (all)."""
    out = {"env_steps_per_s": trainer_steps(name, task, updates if name in OFF_POLICY else 3000)}
    if name in OFF_POLICY:
        out.update(update_rate(name, task, updates))
    return out


def update_rate(name: str, task: str, updates: int) -> dict:
    from dac_ros.algos import ALGORITHMS
    from dac_ros.config import config_for
    from dac_ros.envs import env_spec
    from dac_ros.types import Transition

    spec = env_spec(task)
    obs_dim, act_dim, low, high = spec.dims()
    cfg = config_for(name, task, {"warmup_steps": 0, "device": "cpu"})
    if hasattr(cfg, "rnd_epochs"):
        cfg.rnd_epochs = 1
    algo = ALGORITHMS[name](spec, cfg, seed=0)
    rng = np.random.default_rng(0)
    if algo.uses_demonstrations:
        algo.set_demonstrations(synthetic_demonstrations(obs_dim, act_dim, low, high))
    for i in range(2000):  # consecutive steps of 100-step episodes
        algo.observe(Transition(i, "bench", i // 100, i % 100, 1, task, rng.normal(size=obs_dim).astype(np.float32),
                                rng.uniform(low, high).astype(np.float32), 1.0, 1.0,
                                rng.normal(size=obs_dim).astype(np.float32), False, i % 100 == 99))
    for _ in range(10):
        algo.update()
    with FlopCounterMode(display=False) as fc:
        algo.update()
    flops = fc.get_total_flops()
    t = time.perf_counter()
    for _ in range(updates):
        algo.update()
    return {"updates_per_s": updates / (time.perf_counter() - t), "flops_per_update": flops}


def synthetic_demonstrations(obs_dim: int, act_dim: int, low, high, n: int = 2500):
    """Random stand-in demonstrations of the right shapes (throughput does not depend on their content)."""
    from dac_ros.types import Demonstrations

    rng = np.random.default_rng(0)
    return Demonstrations(rng.normal(size=(n, obs_dim)).astype(np.float32),
                          rng.uniform(low, high, (n, act_dim)).astype(np.float32),
                          rng.normal(size=(n, obs_dim)).astype(np.float32), np.zeros(n, np.float32),
                          np.zeros(n, np.float32), np.repeat(np.arange(25), n // 25), {})


def trainer_steps(name: str, task: str, steps: int, rerun: bool = False) -> float:
    """Env steps/s of the in-process trainer, one update per step, after a 1000-step warm-up."""
    import tempfile

    from dac_ros.algos import ALGORITHMS
    from dac_ros.config import RunConfig
    from dac_ros.demos import save_npz
    from dac_ros.envs import env_spec
    from dac_ros.trainer import InProcessTrainer

    demos = ""
    if ALGORITHMS[name].uses_demonstrations:
        demos = tempfile.mktemp(suffix=".npz")
        save_npz(demos, synthetic_demonstrations(*env_spec(task).dims()))
    overrides = {"warmup_steps": 1000, "device": "cpu", **({"rnd_epochs": 1} if name == "dac" else {})}
    run = RunConfig(task=task, algorithm=name, total_steps=1000 + steps, eval_interval=0, eval_episodes=0,
                    demos=demos, algo=overrides)
    hooks = []
    if rerun:
        from dac_ros.viz import RunLogger

        hooks.append(RunLogger("bench", "learner", sink="rrd", path=tempfile.mkdtemp()))
    trainer = InProcessTrainer(run, hooks=hooks)
    trainer.train(steps=1000)
    t = time.perf_counter()
    trainer.train(steps=steps)
    return steps / (time.perf_counter() - t)


def sb3_sac(task: str, updates: int) -> dict:
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        subprocess.run([sys.executable, "-m", "pip", "install", "-q", SB3], check=True)
    import gymnasium as gym
    from stable_baselines3 import SAC

    env = gym.make(task)
    model = SAC("MlpPolicy", env, batch_size=256, learning_starts=1000, train_freq=1, gradient_steps=1,
                policy_kwargs={"net_arch": [256, 256]}, device="cpu", seed=0, verbose=0)
    model.learn(total_timesteps=1000)
    t = time.perf_counter()
    model.learn(total_timesteps=updates, reset_num_timesteps=False)
    steps_per_s = updates / (time.perf_counter() - t)
    model.train(gradient_steps=5, batch_size=256)
    with FlopCounterMode(display=False) as fc:
        model.train(gradient_steps=1, batch_size=256)
    flops = fc.get_total_flops()
    t = time.perf_counter()
    model.train(gradient_steps=updates, batch_size=256)
    return {"updates_per_s": updates / (time.perf_counter() - t), "flops_per_update": flops,
            "env_steps_per_s": steps_per_s}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="Hopper-v5")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--updates", type=int, default=300)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--baselines", default="ddpgfd,gail,pofd,pofd_bc",
                   help="further algorithms to report beside DAC (comma-separated; empty for none)")
    p.add_argument("--with-rerun", action="store_true", help="also time DAC's trainer with Rerun logging on")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    names = ["sac", "dac", *(n for n in a.baselines.split(",") if n)]
    runs: dict[str, list[dict]] = {"sb3_sac": [], **{n: [] for n in names}}
    for _ in range(a.repeats):  # interleaved, so drifting machine load hits every contender alike
        runs["sb3_sac"].append(sb3_sac(a.task, a.updates))
        for n in names:
            runs[n].append(ours(n, a.task, a.updates))
    peak = matmul_peak(a.threads)
    med = {k: {f: statistics.median(r[f] for r in v) for f in v[0]} for k, v in runs.items()}
    out = {"task": a.task, "threads": a.threads, "batch": 256, "hidden": [256, 256], "matmul_peak_gflops":
           peak / 1e9}
    base = med["sb3_sac"]
    print(f"{'':8s} {'updates/s':>10s} {'x SB3':>7s} {'env steps/s':>12s} {'x SB3':>7s} {'GFLOP/upd':>10s} "
          f"{'roofline':>9s}")
    for k, m in med.items():
        row = {"env_steps_per_s": round(m["env_steps_per_s"], 1),
               "env_steps_ratio_vs_sb3": round(m["env_steps_per_s"] / base["env_steps_per_s"], 3)}
        if "updates_per_s" in m:
            frac = m["flops_per_update"] * m["updates_per_s"] / peak
            row.update(updates_per_s=round(m["updates_per_s"], 1),
                       updates_ratio_vs_sb3=round(m["updates_per_s"] / base["updates_per_s"], 3),
                       gflop_per_update=round(m["flops_per_update"] / 1e9, 4), roofline_fraction=round(frac, 4))
            print(f"{k:8s} {m['updates_per_s']:10.1f} {row['updates_ratio_vs_sb3']:7.2f} "
                  f"{m['env_steps_per_s']:12.1f} {row['env_steps_ratio_vs_sb3']:7.2f} "
                  f"{m['flops_per_update'] / 1e9:10.3f} {frac:9.1%}")
        else:  # on-policy: one update per rollout, so only env steps/s compare
            print(f"{k:8s} {'-':>10s} {'-':>7s} {m['env_steps_per_s']:12.1f} {row['env_steps_ratio_vs_sb3']:7.2f} "
                  f"{'-':>10s} {'-':>9s}")
        out[k] = row
    if a.with_rerun:
        off = statistics.median(trainer_steps("dac", a.task, a.updates) for _ in range(a.repeats))
        on = statistics.median(trainer_steps("dac", a.task, a.updates, rerun=True) for _ in range(a.repeats))
        print(f"DAC trainer env steps/s: without Rerun {off:.1f}, with Rerun {on:.1f}, ratio {on / off:.3f}")
        out["rerun"] = {"without": round(off, 1), "with": round(on, 1), "ratio": round(on / off, 3)}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
