"""The machine a result was computed on, and what it can run: CPU model and vector/matrix extensions,
native bfloat16, the record written beside every result row."""

import os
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


ISA_FLAGS = ("avx2", "fma", "avx512f", "avx512_bf16", "amx_tile", "amx_bf16", "amx_int8")
"""The vector/matrix extensions that decide which float32/bf16 kernels run (and so their rounding)."""


def _cpuinfo(key: str) -> str:
    """The first `key` line's value in /proc/cpuinfo ("unknown" where the file or the line does not exist)."""
    try:
        with open("/proc/cpuinfo") as f:
            return next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith(key)), "unknown")
    except OSError:
        return "unknown"


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo ("unknown" where that file does not exist)."""
    return _cpuinfo("model name")


def cpu_vendor() -> str:
    """The CPU's vendor_id from /proc/cpuinfo (GenuineIntel, AuthenticAMD; "unknown" where that file does not exist)."""
    return _cpuinfo("vendor_id")


def mkl_hint(precision: str = "fp32") -> str | None:
    """A start-up line where DAC_MKL_DISPATCH=auto would give MKL's AVX-512 kernels (an AMD CPU with AVX-512) and
    could not (dac_ros.mkl.fallback names why): float32 GEMMs then run MKL's AVX2 kernels. None elsewhere."""
    from dac_ros.mkl import ENV, fallback, requested

    if precision != "fp32" or requested() != "auto" or not fallback():
        return None
    return (
        f"note: MKL runs its AVX2 kernels on this AMD CPU, not its AVX-512 ones ({ENV}=auto could not switch "
        f"them: {fallback()}); on an AMD EPYC with AVX-512 they gave 1.3-2.1x the updates/s of the float32 "
        "update (benchmarks/README.md, dac_ros/mkl.py)"
    )


def machine_record() -> dict[str, Any]:
    """What a result depends on of the machine it was computed on: CPU model, extensions, cores, torch, and
    MKL's kernel choice (dac_ros/mkl.py)."""
    from dac_ros.mkl import mode

    flags = cpu_flags()
    return {
        "cpu": cpu_model(),
        "isa": [f for f in ISA_FLAGS if f in flags],
        "cores": os.cpu_count(),
        "torch": torch.__version__,
        "mkl_dispatch": mode(),  # DAC_MKL_DISPATCH (dac_ros/mkl.py): which of MKL's float32 kernels ran
    }


def native_bf16(device: torch.device) -> bool:
    """True where bfloat16 matmuls run natively: AMX or AVX512-BF16 (oneDNN) on the CPU, Ampere+ on CUDA."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return bool(cpu_flags() & {"amx_bf16", "avx512_bf16"}) and torch.backends.mkldnn.is_available()


def check_precision(precision: str, device: torch.device) -> None:
    """ValueError when `precision` cannot run on `device` (bf16 without native hardware support)."""
    if precision == "bf16" and not native_bf16(device):
        what = "this GPU" if device.type == "cuda" else "this CPU (no amx_bf16 or avx512_bf16 flag)"
        raise ValueError(
            f"AlgoConfig.precision='bf16' needs native bfloat16 matmuls, which {what} lacks; use precision='fp32'"
        )
