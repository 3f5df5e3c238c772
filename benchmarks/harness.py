"""What the benchmark scripts share: the machine record printed beside every figure, the table of a paired
(A against B) run, algorithms and ensembles with a filled replay, the update rate, and a DAC checkpoint restored.

Every script under speed/, diagnostics/ and soak/ imports from this module and from no other script; this
module imports no script. A script reaches it by putting this folder first on its path:

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: harness.py
    from harness import machine  # noqa: E402

so that `python benchmarks/<kind>/<script>.py` runs from the repository root (or anywhere). The repository
root goes on the path as well, for `dac_ros` without an installed checkout.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

ROOT = Path(__file__).resolve().parent.parent
"""The repository root."""
if str(ROOT) not in sys.path:
    sys.path.insert(1, str(ROOT))
import dac_ros  # noqa: E402, F401 - DAC_MKL_DISPATCH acts here (dac_ros/mkl.py), before any benchmark's first GEMM

EXTENSIONS = (
    "sse4_2",
    "avx2",
    "fma",
    "avx512f",
    "avx512_vnni",
    "avx512_bf16",
    "avx512_fp16",
    "amx_tile",
    "amx_bf16",
    "amx_int8",
)
"""CPU flags that decide matmul speed (printed with the figures)."""


# --- the machine and the paired table ---------------------------------------------------------------------


def machine() -> dict:
    """CPU model, its vector/matrix extensions, the load average, MKL's kernel choice (DAC_MKL_DISPATCH) and the
    commit the figures come from."""
    from dac_ros.machine import cpu_flags, cpu_model
    from dac_ros.mkl import mode

    flags = cpu_flags()
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "extensions": [e for e in EXTENSIONS if e in flags],
        "loadavg": [round(x, 2) for x in os.getloadavg()],
        "torch": torch.__version__,
        "mkl_dispatch": mode(),
        **commit(),
    }


def commit() -> dict:
    """The checkout's commit and whether the code under it (dac_ros, the nodes, msgs) has uncommitted changes."""
    git = lambda *a: subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True).stdout.strip()  # noqa: E731
    code = ("dac_ros", "sim_node", "learner_node", "msgs")
    return {"commit": git("rev-parse", "HEAD"), "code_dirty": bool(git("status", "--porcelain", "-uno", "--", *code))}


def print_machine() -> dict:
    """Print the machine record as the first line of a benchmark's output (`machine: {...}`); returns it."""
    info = machine()
    print(f"machine: {json.dumps(info)}", flush=True)
    return info


def print_paired(runs: dict[str, list[float]], base_of, unit: str, ratio: str) -> dict:
    """The table of an interleaved A/B benchmark: per key the median of its runs, that median over its
    baseline's (`base_of(key)`: the key it is compared with) and every run; the load average at the end
    printed first. Returns {key: {unit: median, ratio: x, "runs": [...]}, "loadavg_end": [...]} for the JSON."""
    end = [round(x, 2) for x in os.getloadavg()]
    print(f"load average at end {end}")
    width = max(len(k) for k in runs) + 2
    print(f"{'':{width}s} {unit:>10s} {ratio.replace('_', ' '):>8s}   runs")
    out: dict = {"loadavg_end": end}
    for key, v in runs.items():
        med, base = statistics.median(v), statistics.median(runs[base_of(key)])
        print(f"{key:{width}s} {med:10.1f} {med / base:8.3f}   {' '.join(f'{x:.1f}' for x in v)}")
        out[key] = {
            unit.replace("/", "_per_"): round(med, 1),
            ratio: round(med / base, 3),
            "runs": [round(x, 1) for x in v],
        }
    return out


# --- an algorithm with a filled replay, and its update rate -----------------------------------------------


def synthetic_demonstrations(obs_dim: int, act_dim: int, low, high, n: int = 2500):
    """Random stand-in demonstrations of the right shapes (throughput does not depend on their content)."""
    from dac_ros.types import Demonstrations

    rng = np.random.default_rng(0)
    return Demonstrations(
        rng.normal(size=(n, obs_dim)).astype(np.float32),
        rng.uniform(low, high, (n, act_dim)).astype(np.float32),
        rng.normal(size=(n, obs_dim)).astype(np.float32),
        np.zeros(n, np.float32),
        np.zeros(n, np.float32),
        np.repeat(np.arange(25), n // 25),
        {},
    )


def random_transition(i: int, task: str, rng: np.random.Generator):
    """Step i of consecutive 100-step episodes of random states and actions in `task`'s shapes."""
    from dac_ros.envs import env_spec
    from dac_ros.types import Transition

    obs_dim, _, low, high = env_spec(task).dims()
    return Transition(
        i,
        "bench",
        i // 100,
        i % 100,
        1,
        task,
        rng.normal(size=obs_dim).astype(np.float32),
        rng.uniform(low, high).astype(np.float32),
        1.0,
        1.0,
        rng.normal(size=obs_dim).astype(np.float32),
        False,
        i % 100 == 99,
    )


def fill(algo, demonstrations: bool, task: str, rng: np.random.Generator) -> None:
    """Random demonstrations (if `demonstrations`) and 2000 random transitions into `algo` (an algorithm or
    one seed of an ensemble, dac_ros.run.ensemble.SeedView)."""
    from dac_ros.envs import env_spec

    obs_dim, act_dim, low, high = env_spec(task).dims()
    if demonstrations:
        algo.set_demonstrations(synthetic_demonstrations(obs_dim, act_dim, low, high))
    for i in range(2000):
        algo.observe(random_transition(i, task, rng))


def filled_algorithm(name: str, task: str, **overrides):
    """`name` on `task` with 2000 random transitions (and random demonstrations) stored, not yet updated."""
    from dac_ros.algos import ALGORITHMS
    from dac_ros.config import config_for
    from dac_ros.envs import env_spec

    spec = env_spec(task)
    cfg = config_for(name, task, {"warmup_steps": 0, "device": "cpu", **overrides})
    if hasattr(cfg, "rnd_epochs"):
        cfg.rnd_epochs = 1
    algo = ALGORITHMS[name](spec, cfg, seed=0)
    fill(algo, algo.uses_demonstrations, task, np.random.default_rng(0))
    return algo


def update_rate(
    name: str, task: str, updates: int, compile: bool = False, precision: str = "fp32", linear_backend: str = "aten"
) -> dict:
    """updates/s of `name` on a filled replay (after 10 untimed updates) and the FLOPs of one eager update (with
    aten's GEMMs: `linear_backend` changes the kernels, not the arithmetic)."""
    algo = filled_algorithm(name, task, compile=False, precision=precision)
    for _ in range(10):
        algo.update()
    with FlopCounterMode(display=False) as fc:  # the eager update: the compiled one does the same arithmetic
        algo.update()
    flops = fc.get_total_flops()
    if compile:
        algo = filled_algorithm(name, task, compile=True, precision=precision, linear_backend=linear_backend)
        for _ in range(10):  # the first call compiles (announced with its time), later ones specialise
            algo.update()
    t = time.perf_counter()
    for _ in range(updates):
        algo.update()
    return {"updates_per_s": updates / (time.perf_counter() - t), "flops_per_update": flops}


# --- many seeds as one model (dac_ros/run/ensemble.py) ----------------------------------------------------


def filled_ensemble(name: str, task: str, n_seeds: int, **overrides):
    """`name` on `task` for seeds 0..E-1, each seed's replay holding 2000 random transitions (DAC: random
    demonstrations, one RND epoch per seed), not yet updated; `overrides`: config fields (compile, precision)."""
    from dac_ros.algos import ALGORITHMS
    from dac_ros.config import config_for
    from dac_ros.envs import env_spec
    from dac_ros.run.ensemble import SeedView

    cfg = config_for(name, task, {"warmup_steps": 0, "device": "cpu", **overrides})
    if hasattr(cfg, "rnd_epochs"):
        cfg.rnd_epochs = 1
    algo = ALGORITHMS[name](env_spec(task), cfg, seed=0, seeds=list(range(n_seeds)))
    rng = np.random.default_rng(0)
    for v in [SeedView(algo, e) for e in range(n_seeds)] if n_seeds > 1 else [algo]:
        fill(v, algo.uses_demonstrations, task, rng)
    return algo


def per_seed_rate(name: str, task: str, n_seeds: int, updates: int, **overrides) -> float:
    """E x (updates/s) of an ensemble of E seeds: what E separate runs would each need to reach to match it."""
    algo = filled_ensemble(name, task, n_seeds, **overrides)
    for _ in range(5):  # compile=true: the first compiles (announced with its time)
        algo.update()
    t = time.perf_counter()
    for _ in range(updates):
        algo.update()
    return n_seeds * updates / (time.perf_counter() - t)


ENSEMBLE_MODES = {
    "": {"compile": False},
    "/compiled": {"compile": True},
    "/bf16": {"precision": "bf16", "compile": False},
    "/bf16+compiled": {"compile": True, "precision": "bf16"},
}
"""Label suffix -> config overrides of the modes ensemble_rates() can time ("" is eager float32)."""


def ensemble_rates(task: str, sizes: list[int], updates: int, repeats: int, names=("sac", "dac"), modes=("",)) -> dict:
    """Median per-seed updates/s by algorithm (+ mode suffix, ENSEMBLE_MODES) and E (interleaved repeats)."""
    runs: dict[str, dict[int, list[float]]] = {n + m: {e: [] for e in sizes} for n in names for m in modes}
    for _ in range(repeats):
        for n in names:
            for m in modes:
                for e in sizes:
                    runs[n + m][e].append(per_seed_rate(n, task, e, max(10, updates // e), **ENSEMBLE_MODES[m]))
    return {n: {e: round(statistics.median(v), 1) for e, v in by.items()} for n, by in runs.items()}


# --- a trained run's state --------------------------------------------------------------------------------


def restore(path: str):
    """The DAC algorithm of a checkpoint (eager), its state restored: (algorithm, tensors, meta)."""
    from dac_ros.run.checkpoint import load_checkpoint

    tensors, meta = load_checkpoint(path)
    if meta["algorithm"] != "dac":
        raise SystemExit(f"{path} is a {meta['algorithm']} checkpoint; a dac one expected")
    algo = filled_algorithm("dac", meta["task"], compile=False)
    algo.load_state_dict(tensors, meta)
    return algo, tensors, meta
