"""How an off-policy update runs: compiled with torch.compile (`AlgoConfig.compile`) and with its hidden
layers in bfloat16 (`AlgoConfig.precision`). The update's equations stay in the algorithm files; this
module only wraps `Algorithm.update`.

- compile: the whole `update()` (replay sampling, every loss, its backward, the Adam steps and the Polyak
  step) goes through `torch.compile`. Dynamo splits it where it cannot trace (each `backward()`, the fused
  Adam kernel, the generator draws), so the random numbers come from the algorithm's generator exactly as
  in eager mode; the pieces in between become inductor kernels, forward and backward. The same seed gives
  bit-identical results within one mode; compiled and eager differ in the last bits (other kernels).
- precision "bf16": the hidden-to-hidden matmuls run under bfloat16 autocast (`networks.MLP`,
  `networks.QEnsemble`); the input layer (17 wide on Hopper) and the narrow output heads stay float32,
  as does everything else. Refused with a ValueError where the hardware has no native bfloat16.
"""

from __future__ import annotations

import functools
import os
import sys
import time
from collections.abc import Callable
from typing import Any

import torch


def cpu_flags() -> set[str]:
    """The CPU's feature flags from /proc/cpuinfo (empty where that file does not exist)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def native_bf16(device: torch.device) -> bool:
    """True where bfloat16 matmuls run natively: AMX or AVX512-BF16 (oneDNN) on the CPU, Ampere+ on CUDA."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return bool(cpu_flags() & {"amx_bf16", "avx512_bf16"}) and torch.backends.mkldnn.is_available()


def check_precision(precision: str, device: torch.device) -> None:
    """ValueError when `precision` cannot run on `device` (bf16 without native hardware support)."""
    if precision == "bf16" and not native_bf16(device):
        what = "this GPU" if device.type == "cuda" else "this CPU (no amx_bf16 or avx512_bf16 flag)"
        raise ValueError(f"AlgoConfig.precision='bf16' needs native bfloat16 matmuls, which {what} lacks; "
                         "use precision='fp32'")


@functools.cache
def compile_available() -> str:
    """'' when torch.compile works here (a tiny function compiled and run once per process), else why not."""
    try:
        probe = torch.compile(lambda x: torch.relu(x) * 2.0 + 1.0, fullgraph=True)
        probe(torch.ones(4))
    except Exception as e:  # noqa: BLE001 - any failure means: no compiler toolchain, fall back to eager
        return f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
    return ""


def inductor_cache_dir() -> str:
    """Where inductor caches compiled graphs across runs (TORCHINDUCTOR_CACHE_DIR, else torch's default)."""
    try:
        from torch._inductor.runtime.cache_dir_utils import cache_dir

        return cache_dir()
    except Exception:  # noqa: BLE001 - a private helper: name the variable instead
        return os.environ.get("TORCHINDUCTOR_CACHE_DIR", "torch's default inductor cache")


class UpdateRunner:
    """Algorithm.update as configured: applies the precision to the networks and compiles on the first call
    (so the subclass has built its networks), prints one line with the compile time, and falls back to eager,
    announced in one line, where torch.compile is unavailable."""

    def __init__(self, algo: Any, update: Callable[..., Any]):
        self.algo, self.eager = algo, update
        self.fn: Callable[..., Any] | None = None

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        if self.fn is not None:
            return self.fn(*args, **kwargs)
        algo, cfg = self.algo, self.algo.cfg
        label = type(algo).__name__
        if cfg.precision == "bf16":
            from dac_ros.networks import set_hidden_bf16

            for module in algo.modules().values():
                set_hidden_bf16(module)
        if not cfg.compile:
            self.fn = self.eager
            return self.fn(*args, **kwargs)
        reason = compile_available()
        if reason:
            print(f"torch.compile unavailable ({reason}); {label} updates run eagerly", file=sys.stderr)
            self.fn = self.eager
            return self.fn(*args, **kwargs)
        compiled = torch.compile(self.eager)
        t = time.perf_counter()
        out = compiled(*args, **kwargs)
        print(f"compiled {label} update in {time.perf_counter() - t:.1f} s (cache {inductor_cache_dir()})",
              file=sys.stderr)
        self.fn = compiled
        return out
