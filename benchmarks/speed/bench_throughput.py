"""Learner throughput: updates/s of this project's SAC, DAC and DDPGfD, eager and compiled
(`AlgoConfig.compile`, dac_ros/algos/common/compiled.py), against Stable-Baselines3's SAC (PyTorch) and SBX's SAC
(`sbx-rl`, Stable-Baselines3 in JAX, its update one jit-compiled XLA program) on the same task (batch
256, 256x256 networks, same thread count), and env steps/s of the in-process trainer with one update per
step, measured side by side in one invocation and printed as ratios. Each figure is also a fraction of
the FLOP roofline: FLOPs per update (counted by torch's FlopCounterMode on the eager update; SBX is
taken to do SB3's FLOPs, the same networks and losses) times updates/s over the matmul peak measured in
the same run. The CPU model, its vector/matrix extensions and the load average are printed with it.

Usage:
    bash benchmarks/speed/setup_sbx.sh   # once: SBX pinned into build/sbx-venv (never the project venv)
    .venv/bin/python benchmarks/speed/bench_throughput.py [--task Hopper-v5] [--threads 2] [--updates 300]
Stable-Baselines3 is installed into the venv for this benchmark only (pinned below) when missing; SBX runs
in a subprocess of build/sbx-venv that prints one JSON line (`--sbx-worker`), pinned to --threads CPUs.
`--mkl-isa` adds SB3's SAC and each off-policy algorithm compiled (and with every backend asked for) under
`DAC_MKL_DISPATCH=isa` (MKL's kernels by instruction set, dac_ros/mkl.py), measured in a subprocess of the same
venv (`--isa-worker`) each repeat, interleaved with the rest; every other row runs MKL as shipped (this script
sets DAC_MKL_DISPATCH=vendor for itself unless the variable is set: the default, auto, picks isa on an AMD CPU with
AVX-512, where the mkl_isa rows are then the default's).
Last line: one JSON object with the figures (keys sb3_sac, sbx_sac, sac, dac, ddpgfd, ensemble).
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

os.environ.setdefault("DAC_MKL_DISPATCH", "vendor")  # the plain rows as shipped; the mkl_isa rows: isa

import torch  # noqa: E402
from torch.utils.flop_counter import FlopCounterMode  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: harness.py
from harness import ROOT, ensemble_rates, machine, synthetic_demonstrations, update_rate  # noqa: E402

SB3 = "stable-baselines3==2.9.2"
SBX_PYTHON = str(ROOT / "build/sbx-venv/bin/python")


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


def ours(name: str, task: str, updates: int, compile: bool = False, linear_backend: str = "aten") -> dict:
    """updates/s and FLOPs per update (off-policy algorithms) and in-process trainer env steps/s (all)."""
    steps = updates if name in OFF_POLICY else 3000
    out = {"env_steps_per_s": trainer_steps(name, task, steps, compile=compile, linear_backend=linear_backend)}
    if name in OFF_POLICY:
        out.update(update_rate(name, task, updates, compile=compile, linear_backend=linear_backend))
    return out


def trainer_steps(
    name: str, task: str, steps: int, rerun: bool = False, compile: bool = False, linear_backend: str = "aten"
) -> float:
    """Env steps/s of the in-process trainer, one update per step, after a 1000-step warm-up."""
    import tempfile

    from dac_ros.algos import ALGORITHMS
    from dac_ros.config import RunConfig
    from dac_ros.envs import env_spec
    from dac_ros.run.demos import save_npz
    from dac_ros.run.trainer import InProcessTrainer

    demos = ""
    if ALGORITHMS[name].uses_demonstrations:
        demos = tempfile.mktemp(suffix=".npz")
        save_npz(demos, synthetic_demonstrations(*env_spec(task).dims()))
    overrides = {"warmup_steps": 1000, "device": "cpu", **({"rnd_epochs": 1} if name == "dac" else {})}
    if name in OFF_POLICY:
        overrides["compile"] = compile
    if linear_backend != "aten":
        overrides["linear_backend"] = linear_backend
    run = RunConfig(
        task=task,
        algorithm=name,
        total_steps=1100 + steps,
        eval_interval=0,
        eval_episodes=0,
        demos=demos,
        algo=overrides,
    )
    hooks = []
    if rerun:
        from dac_ros.viz import RunLogger

        hooks.append(RunLogger("bench", "learner", sink="rrd", path=tempfile.mkdtemp()))
    trainer = InProcessTrainer(run, hooks=hooks)
    trainer.train(steps=1100)  # 1000 random steps, then 100 with updates (compiled at start-up: warm_up)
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
    model = SAC(
        "MlpPolicy",
        env,
        batch_size=256,
        learning_starts=1000,
        train_freq=1,
        gradient_steps=1,
        policy_kwargs={"net_arch": [256, 256]},
        device="cpu",
        seed=0,
        verbose=0,
    )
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
    return {
        "updates_per_s": updates / (time.perf_counter() - t),
        "flops_per_update": flops,
        "env_steps_per_s": steps_per_s,
    }


def sbx_sac(task: str, updates: int, threads: int) -> dict:
    """SBX's SAC, measured like sb3_sac, in build/sbx-venv (benchmarks/speed/setup_sbx.sh) as a subprocess."""
    if not os.path.exists(SBX_PYTHON):
        subprocess.run(["bash", str(ROOT / "benchmarks/speed/setup_sbx.sh")], check=True)
    cmd = [SBX_PYTHON, __file__, "--sbx-worker", "--task", task, "--updates", str(updates), "--threads", str(threads)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def native_bf16_cpu() -> bool:
    from dac_ros.machine import native_bf16

    return native_bf16(torch.device("cpu"))


def isa_rows(task: str, updates: int, threads: int, names: list[str], backends: list[str], bf16: bool) -> dict:
    """SB3's SAC and `names` compiled (aten and `backends`) under DAC_MKL_DISPATCH=isa, in a subprocess of this
    venv (the variable acts at the process's first GEMM, so it cannot be switched on within this one)."""
    cmd = [sys.executable, __file__, "--isa-worker", "--task", task, "--updates", str(updates)]
    cmd += ["--threads", str(threads), "--baselines", ",".join(names), "--isa-backends", ",".join(backends)]
    cmd += [] if bf16 else ["--no-bf16"]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env={**os.environ, "DAC_MKL_DISPATCH": "isa"})
    return json.loads(out.stdout.strip().splitlines()[-1])


def isa_worker(task: str, updates: int, threads: int, names: list[str], backends: list[str], bf16: bool) -> None:
    """Runs under DAC_MKL_DISPATCH=isa: one JSON line of rows, keyed as main's table keys them."""
    import dac_ros.mkl

    torch.set_num_threads(threads)
    if dac_ros.mkl.mode() != "isa":
        raise SystemExit(f"--isa-worker: MKL dispatch is {dac_ros.mkl.mode()!r}, not isa")
    rows = {"sb3_sac/mkl_isa": sb3_sac(task, updates)}
    for n in names:
        rows[f"{n}/mkl_isa+compiled"] = ours(n, task, updates, compile=True)
        for b in backends:
            rows[f"{n}/mkl_isa+{b}+compiled"] = ours(n, task, updates, compile=True, linear_backend=b)
    if bf16 and "sac" in names:  # the thin float32 layers beside bf16's oneDNN GEMMs go through MKL too
        r = update_rate("sac", task, updates, compile=True, precision="bf16")
        rows["sac/mkl_isa+bf16+compiled"] = {**r, "env_steps_per_s": float("nan")}
    print(json.dumps(rows))


def sbx_worker(task: str, updates: int, threads: int) -> None:
    """Runs inside build/sbx-venv: SBX SAC with SB3's settings, one JSON line (flops: SB3's, filled in by main)."""
    os.sched_setaffinity(0, set(sorted(os.sched_getaffinity(0))[:threads]))  # XLA's threads on --threads CPUs
    import gymnasium as gym
    import jax
    from sbx import SAC

    env = gym.make(task)
    model = SAC(
        "MlpPolicy",
        env,
        batch_size=256,
        learning_starts=1000,
        train_freq=1,
        gradient_steps=1,
        policy_kwargs={"net_arch": [256, 256]},
        seed=0,
        verbose=0,
    )
    model.learn(total_timesteps=1000)
    model.learn(total_timesteps=50, reset_num_timesteps=False)  # jit-compiles the update
    t = time.perf_counter()
    model.learn(total_timesteps=updates, reset_num_timesteps=False)
    steps_per_s = updates / (time.perf_counter() - t)
    for _ in range(5):
        model.train(gradient_steps=1, batch_size=256)
    jax.block_until_ready(model.policy.qf_state.params)
    t = time.perf_counter()
    for _ in range(updates):  # one update per call, as in training with gradient_steps=1
        model.train(gradient_steps=1, batch_size=256)
    jax.block_until_ready(model.policy.qf_state.params)
    print(
        json.dumps(
            {
                "updates_per_s": updates / (time.perf_counter() - t),
                "env_steps_per_s": steps_per_s,
                "jax": jax.__version__,
            }
        )
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="Hopper-v5")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--updates", type=int, default=300)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument(
        "--baselines",
        default="ddpgfd,gail,pofd,pofd_bc",
        help="further algorithms to report beside DAC (comma-separated; empty for none)",
    )
    p.add_argument("--with-rerun", action="store_true", help="also time DAC's trainer with Rerun logging on")
    p.add_argument("--no-bf16", action="store_true", help="skip the precision=bf16 row of SAC")
    p.add_argument(
        "--onednn", action="store_true", help="also each off-policy algorithm compiled with linear_backend=onednn"
    )
    p.add_argument(
        "--onednn-wide",
        action="store_true",
        help="also each off-policy algorithm compiled with linear_backend=onednn_wide (the 256-wide layers only)",
    )
    p.add_argument(
        "--mkl-isa",
        action="store_true",
        help="also SB3's SAC and each off-policy algorithm compiled under DAC_MKL_DISPATCH=isa (a subprocess)",
    )
    p.add_argument("--ensemble", default="1,4,5,8", help="ensemble sizes E of sac and dac ('' skips them)")
    p.add_argument("--sbx-worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--isa-worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--isa-backends", default="", help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.sbx_worker:
        return sbx_worker(a.task, a.updates, a.threads)
    if a.isa_worker:
        names = [n for n in a.baselines.split(",") if n in OFF_POLICY]
        bf16 = not a.no_bf16 and native_bf16_cpu()
        return isa_worker(a.task, a.updates, a.threads, names, [b for b in a.isa_backends.split(",") if b], bf16)
    torch.set_num_threads(a.threads)
    from dac_ros.algos.common.compiled import compile_available
    from dac_ros.machine import native_bf16

    info = machine()
    print(
        f"machine: {info['cpu']}, {info['cores']} cores, extensions {' '.join(info['extensions'])}; "
        f"torch {info['torch']}; MKL dispatch {info['mkl_dispatch']} (the mkl_isa rows: isa); "
        f"load average at start {info['loadavg']}"
    )
    names = ["sac", "dac", *(n for n in a.baselines.split(",") if n)]
    modes = {n: ["eager", "compiled"] if n in OFF_POLICY and not compile_available() else ["eager"] for n in names}
    if compile_available():
        print(f"torch.compile unavailable ({compile_available()}): eager only")
    bf16 = not a.no_bf16 and native_bf16(torch.device("cpu"))
    backends = [b for b, on in (("onednn", a.onednn), ("onednn_wide", a.onednn_wide)) if on]
    keys = [
        "sb3_sac",
        "sbx_sac",
        *(f"{n}/{m}" for n in names for m in modes[n]),
        *(["sac/bf16", "sac/bf16+compiled"] if bf16 else []),
        *(f"{n}/{b}+compiled" for b in backends for n in names if "compiled" in modes[n]),
    ]
    isa_names = [n for n in names if n in OFF_POLICY and "compiled" in modes[n]] if a.mkl_isa else []
    if a.mkl_isa:
        keys += ["sb3_sac/mkl_isa", *(f"{n}/mkl_isa+compiled" for n in isa_names)]
        keys += [f"{n}/mkl_isa+{b}+compiled" for b in backends for n in isa_names]
        keys += ["sac/mkl_isa+bf16+compiled"] if bf16 and "sac" in isa_names else []
    runs: dict[str, list[dict]] = {k: [] for k in keys}
    for _ in range(a.repeats):  # interleaved, so drifting machine load hits every contender alike
        runs["sb3_sac"].append(sb3_sac(a.task, a.updates))
        runs["sbx_sac"].append(sbx_sac(a.task, a.updates, a.threads))
        for n in names:
            for m in modes[n]:
                runs[f"{n}/{m}"].append(ours(n, a.task, a.updates, compile=m == "compiled"))
            for b in backends:
                if f"{n}/{b}+compiled" in runs:
                    runs[f"{n}/{b}+compiled"].append(ours(n, a.task, a.updates, compile=True, linear_backend=b))
        if a.mkl_isa:
            for k, row in isa_rows(a.task, a.updates, a.threads, isa_names, backends, bf16).items():
                runs[k].append(row)
        if bf16:  # updates/s only (the trainer's env steps/s would add nothing new)
            for k, c in (("sac/bf16", False), ("sac/bf16+compiled", True)):
                r = update_rate("sac", a.task, a.updates, compile=c, precision="bf16")
                runs[k].append({**r, "env_steps_per_s": float("nan")})
    peak = matmul_peak(a.threads)
    med = {k: {f: statistics.median(r[f] for r in v) for f in v[0] if f != "jax"} for k, v in runs.items()}
    med["sbx_sac"]["flops_per_update"] = med["sb3_sac"]["flops_per_update"]  # same networks and losses
    info["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    out = {
        "task": a.task,
        "threads": a.threads,
        "batch": 256,
        "hidden": [256, 256],
        "machine": info,
        "matmul_peak_gflops": round(peak / 1e9, 1),
        "repeats": a.repeats,
        "updates": a.updates,
    }
    base, sbx = med["sb3_sac"], med["sbx_sac"]
    print(
        f"matmul peak {peak / 1e9:.1f} GFLOP/s (1024^2 float32, {a.threads} threads); "
        f"load average at end {info['loadavg_end']}"
    )
    print(
        f"{'':36s} {'updates/s':>10s} {'x SB3':>7s} {'x SBX':>7s} {'env steps/s':>12s} {'x SB3':>7s} "
        f"{'GFLOP/upd':>10s} {'roofline':>9s}"
    )
    rows = {}
    for k, m in med.items():
        row = {
            "env_steps_per_s": round(m["env_steps_per_s"], 1),
            "env_steps_ratio_vs_sb3": round(m["env_steps_per_s"] / base["env_steps_per_s"], 3),
        }
        if m["env_steps_per_s"] != m["env_steps_per_s"]:  # NaN: not measured (the bf16 rows)
            row = {"env_steps_per_s": None, "env_steps_ratio_vs_sb3": None}
        if "updates_per_s" in m:
            frac = m["flops_per_update"] * m["updates_per_s"] / peak
            row.update(
                updates_per_s=round(m["updates_per_s"], 1),
                updates_ratio_vs_sb3=round(m["updates_per_s"] / base["updates_per_s"], 3),
                updates_ratio_vs_sbx=round(m["updates_per_s"] / sbx["updates_per_s"], 3),
                gflop_per_update=round(m["flops_per_update"] / 1e9, 4),
                roofline_fraction=round(frac, 4),
            )
            steps = "-" if row["env_steps_per_s"] is None else f"{row['env_steps_per_s']:.1f}"
            steps_ratio = "-" if row["env_steps_per_s"] is None else f"{row['env_steps_ratio_vs_sb3']:.2f}"
            print(
                f"{k:36s} {m['updates_per_s']:10.1f} {row['updates_ratio_vs_sb3']:7.2f} "
                f"{row['updates_ratio_vs_sbx']:7.2f} {steps:>12s} {steps_ratio:>7s} "
                f"{m['flops_per_update'] / 1e9:10.3f} {frac:9.1%}"
            )
        else:  # on-policy: one update per rollout, so only env steps/s compare
            print(
                f"{k:36s} {'-':>10s} {'-':>7s} {'-':>7s} {m['env_steps_per_s']:12.1f} "
                f"{row['env_steps_ratio_vs_sb3']:7.2f} {'-':>10s} {'-':>9s}"
            )
        rows[k] = row
    for k in ("sb3_sac", "sbx_sac"):
        out[k] = rows[k]
    for n in names:  # the headline figure of each algorithm: its faster mode, with both modes beside it
        by_mode = {m: rows[f"{n}/{m}"] for m in modes[n]}
        best = max(by_mode, key=lambda m: by_mode[m].get("updates_per_s", by_mode[m]["env_steps_per_s"]))
        out[n] = {**by_mode[best], "mode": best, "modes": by_mode}
    for n in names:  # float32 with oneDNN's GEMMs (AlgoConfig.linear_backend), beside the modes, not the headline
        for b in backends:
            if f"{n}/{b}+compiled" in rows:
                out[n][f"{b}+compiled"] = rows[f"{n}/{b}+compiled"]
    if a.mkl_isa:  # under DAC_MKL_DISPATCH=isa, beside the modes, not the headline
        out["sb3_sac"]["mkl_isa"] = rows["sb3_sac/mkl_isa"]
        if "sac/mkl_isa+bf16+compiled" in rows:
            out["sac"]["mkl_isa+bf16+compiled"] = rows["sac/mkl_isa+bf16+compiled"]
        for n in isa_names:
            out[n]["mkl_isa+compiled"] = rows[f"{n}/mkl_isa+compiled"]
            for b in backends:
                out[n][f"mkl_isa+{b}+compiled"] = rows[f"{n}/mkl_isa+{b}+compiled"]
    if bf16:
        out["sac"]["bf16"] = {"eager": rows["sac/bf16"], "compiled": rows["sac/bf16+compiled"]}
    if a.ensemble:  # per-seed updates/s of E seeds as one model (benchmarks/speed/bench_ensemble.py)
        sizes = sorted({1, *(int(x) for x in a.ensemble.split(","))})
        compiled = "compiled" in modes["sac"]  # eager, compiled, and bf16 (compiled where it can be)
        ens_modes = [
            "",
            *(["/compiled"] if compiled else []),
            *([("/bf16+compiled" if compiled else "/bf16")] if bf16 else []),
        ]
        out["ensemble"] = ensemble_rates(a.task, sizes, a.updates, a.repeats, modes=ens_modes)
        for n, by in out["ensemble"].items():
            print(
                f"ensemble {n}: per-seed updates/s "
                + ", ".join(
                    f"E={e} {r:.1f} ({r / by[1]:.2f}x E=1, {r / base['updates_per_s']:.2f}x SB3)" for e, r in by.items()
                )
            )
    else:
        out["ensemble"] = None
    if a.with_rerun:
        off = statistics.median(trainer_steps("dac", a.task, a.updates) for _ in range(a.repeats))
        on = statistics.median(trainer_steps("dac", a.task, a.updates, rerun=True) for _ in range(a.repeats))
        print(f"DAC trainer env steps/s: without Rerun {off:.1f}, with Rerun {on:.1f}, ratio {on / off:.3f}")
        out["rerun"] = {"without": round(off, 1), "with": round(on, 1), "ratio": round(on / off, 3)}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
