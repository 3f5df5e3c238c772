"""Floating-point mode of the training and acting threads: denormal floats flushed to zero.

Over a long run, Adam's moments of dead ReLU units (gradient exactly zero) decay geometrically, and weights
under an L2 penalty (DDPGfD) shrink, into the denormal range below 1.2e-38. On x86 CPUs every arithmetic
operation on a denormal takes a slow microcode path: a DDPGfD Hopper-v5 update from the study's checkpoint
at 130k steps took 44 ms with denormals kept and 5.7 ms flushed (`benchmarks/speed/bench_denormal.py`,
docs/algorithm.md "Denormals"). XLA (and so SBX) runs with flush-to-zero on the CPU by default; so does this
project. A flushed value differs from the kept one by less than 1.2e-38 absolute.

The mode (MXCSR's FTZ and DAZ bits) is per thread, and a thread inherits it from the thread that starts it.
`flush_denormals` sets it in the calling thread; the algorithms, the actor and the entry points call it
before their first tensor operation, so the intra-op worker threads torch starts later inherit it too.
`DAC_FLUSH_DENORMAL=0` keeps IEEE gradual underflow (the arithmetic of rows written before this mode).
"""

from __future__ import annotations

import os
import threading

FLUSH_ENV = "DAC_FLUSH_DENORMAL"
"""Environment variable: "1" (default) flushes denormals to zero, "0" keeps them."""

_done = threading.local()


def flush_enabled() -> bool:
    """Whether denormals are flushed (DAC_FLUSH_DENORMAL, default 1); ValueError naming the variable for a
    value other than 0/1/true/false."""
    value = os.environ.get(FLUSH_ENV, "1").strip().lower()
    if value not in ("0", "1", "true", "false"):
        raise ValueError(f"{FLUSH_ENV}={os.environ[FLUSH_ENV]!r}: expected 0 or 1 (or true/false)")
    return value in ("1", "true")


def flush_denormals() -> bool:
    """Put the calling thread in the project's floating-point mode (once per thread; later calls are a
    thread-local lookup). Returns whether denormals are flushed in this thread. Where the CPU has no such
    mode (torch.set_flush_denormal returns False), nothing changes and False is returned."""
    state = getattr(_done, "flushing", None)
    if state is not None:
        return state
    import torch

    flush = flush_enabled()
    state = torch.set_flush_denormal(flush) and flush
    _done.flushing = state
    return state
