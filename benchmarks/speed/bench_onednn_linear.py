"""Issue 37's oneDNN lead, standalone: a two-layer MLP's forward and backward at SAC's Hopper-v5 shapes (batch
256; the critic 17->256->256->1, the policy trunk and head 11->256->256->6; ReLU between layers; eager), its
linear layers run three ways, interleaved in one process and timed by the thread's CPU time (`time.thread_time`,
one torch thread, so the time other processes held the core is left out):
- aten: torch's default `F.linear` (addmm, MKL on x86) forward and backward;
- onednn: every layer a `torch.autograd.Function` whose forward and both backward GEMMs call oneDNN
  (`torch.ops.mkldnn._linear_pointwise`, X @ W.T + b): dX = linear(dY, W.T), dW = linear(dY.T, X.T), the
  transposes copied contiguous first (their copies are timed too), db = dY.sum(0);
- onednn_wide: oneDNN for the 256->256 layer only, aten for the narrow first and last layers (where oneDNN's
  forward was slower, diagnose_update_time.py --gemm-xla).
Each round times `--iters` forward+backward passes of each variant in turn (the order rotating by round); the
ratios are against aten in the same round. The gradients of each variant are compared with aten's (max abs
difference), which says whether the oneDNN path computes the same thing (not bit-identity).

Usage: .venv/bin/python benchmarks/speed/bench_onednn_linear.py [--threads 1] [--rounds 15] [--iters 200]
Prints the CPU, torch version and load average, one line per MLP and variant; last line JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F

ROOT = Path(__file__).resolve().parents[2]
MLPS = {"critic 17-256-256-1": (17, 256, 256, 1), "policy 11-256-256-6": (11, 256, 256, 6)}
VARIANTS = ("aten", "onednn", "onednn_wide")


def onednn_linear(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor | None) -> torch.Tensor:
    return torch.ops.mkldnn._linear_pointwise(x, w, b, "none", [], "")


class OneDNNLinear(torch.autograd.Function):
    """y = x @ w.T + b with every GEMM, forward and backward, in oneDNN."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(x, w)
        return onednn_linear(x, w, b)

    @staticmethod
    def backward(ctx, dy: torch.Tensor):
        x, w = ctx.saved_tensors
        dy = dy.contiguous()
        dx = onednn_linear(dy, w.t().contiguous(), None) if ctx.needs_input_grad[0] else None
        dw = onednn_linear(dy.t().contiguous(), x.t().contiguous(), None)
        return dx, dw, dy.sum(0)


def make_mlp(sizes: tuple[int, ...], gen: torch.Generator) -> list[tuple[torch.Tensor, torch.Tensor]]:
    layers = []
    for i, o in zip(sizes[:-1], sizes[1:]):
        w = (torch.randn(o, i, generator=gen) / i**0.5).requires_grad_()
        b = torch.zeros(o).requires_grad_()
        layers.append((w, b))
    return layers


def forward(variant: str, layers, x: torch.Tensor) -> torch.Tensor:
    for n, (w, b) in enumerate(layers):
        wide = w.shape[0] == w.shape[1] == 256
        if variant == "onednn" or (variant == "onednn_wide" and wide):
            x = OneDNNLinear.apply(x, w, b)
        else:
            x = F.linear(x, w, b)
        if n < len(layers) - 1:
            x = torch.relu(x)
    return x


def step(variant: str, layers, x: torch.Tensor) -> None:
    for w, b in layers:
        w.grad = b.grad = None
    forward(variant, layers, x).square().mean().backward()


def grads(variant: str, layers, x: torch.Tensor) -> list[torch.Tensor]:
    step(variant, layers, x)
    return [t.grad.clone() for wb in layers for t in wb]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--rounds", type=int, default=15)
    p.add_argument("--iters", type=int, default=200, help="forward+backward passes per variant per round")
    p.add_argument("--batch", type=int, default=256)
    a = p.parse_args()
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from harness import machine

    torch.set_num_threads(a.threads)
    m = machine()
    print(
        f"CPU {m['cpu']} | {' '.join(m['extensions'])} | {m['cores']} cores | torch {m['torch']} | threads "
        f"{a.threads} | mkldnn {torch.backends.mkldnn.is_available()} | load {m['loadavg']}",
        flush=True,
    )
    out: dict = {"machine": m, "threads": a.threads, "rounds": a.rounds, "iters": a.iters, "batch": a.batch}
    print(f"{'MLP':22s} {'variant':12s} {'CPU us/pass':>11s} {'x aten':>7s} {'per-round x aten':>17s}  max|dgrad|")
    gen = torch.Generator().manual_seed(0)
    for label, sizes in MLPS.items():
        layers = make_mlp(sizes, gen)
        x = torch.randn(a.batch, sizes[0], generator=gen)
        ref = grads("aten", layers, x)
        diff = {v: max((g - r).abs().max().item() for g, r in zip(grads(v, layers, x), ref)) for v in VARIANTS}
        for v in VARIANTS:  # warm-up
            for _ in range(20):
                step(v, layers, x)
        times: dict[str, list[float]] = {v: [] for v in VARIANTS}
        for r in range(a.rounds):
            order = VARIANTS[r % 3 :] + VARIANTS[: r % 3]
            for v in order:
                c = time.thread_time()
                for _ in range(a.iters):
                    step(v, layers, x)
                times[v].append((time.thread_time() - c) / a.iters * 1e6)
        res: dict = {}
        base = statistics.median(times["aten"])
        for v in VARIANTS:
            med = statistics.median(times[v])
            per = [t / b for t, b in zip(times[v], times["aten"])]
            print(
                f"{label:22s} {v:12s} {med:11.1f} {med / base:7.3f} {min(per):8.3f}-{max(per):.3f}  {diff[v]:.2e}",
                flush=True,
            )
            res[v] = {
                "cpu_us": round(med, 2),
                "ratio": round(med / base, 3),
                "round_ratios": [round(q, 3) for q in per],
                "max_abs_grad_diff": diff[v],
            }
        out[label] = res
    out["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    print(f"load at end {out['loadavg_end']}")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
