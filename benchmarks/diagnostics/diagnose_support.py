"""How well the RND support estimate (Eq. 14-15) separates demonstrated states from others, on a trained
DAC run's own estimate (its checkpoint).

The study's learner statistics show the estimate scoring the agent's replay states near 1 (0.95-0.97 on
Hopper-v5), so DAC's KL terms act nearly everywhere. That is right if the agent stays near the demonstrated
states, and a fault of the estimate if it scores far-away states near 1 as well. This script measures, for
a DAC checkpoint (single seed, as the study writes them):
  - the prediction error ||f_hat(s) - f(s)||^2 of Eq. 15 and the indicator exp(-mu * error) at Table 1's mu
    (the run's), on D_E's states, on the replay's first states (the warm-up's uniform random actions) and
    on its latest states (the trained agent);
  - the same on D_E's states moved by Gaussian noise of sigma = 0.1 ... 3 demonstration standard deviations
    per coordinate (the scale the estimate standardises by), which are off the support by construction;
  - each set's distance to its nearest demonstrated state in those standardised units (the agent's latest
    states binned by that distance, with the indicator per bin), to say how far from D_E each set lies;
  - the indicator each set would get with mu 10x and 100x the run's, from the same errors (Eq. 15 is
    monotone in mu, so only the errors are the estimate; mu sets where it turns);
  - the spread of the label network's output f(s) over D_E, the scale against which an error is large.

Usage:
    .venv/bin/python benchmarks/diagnostics/diagnose_support.py --checkpoint study_state/HalfCheetah-v5/dac_s0/ckpt \
        [--checkpoint ...] [--states 2000]
Last line: one JSON object (per checkpoint, per state set: error quantiles, indicator means at the three mu,
nearest-demonstration distance quantiles).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

NOISE = (0.1, 0.3, 1.0, 3.0)
MU_FACTORS = (1, 10, 100)


def nearest(x: torch.Tensor, ref: torch.Tensor, chunk: int = 512) -> torch.Tensor:
    """Euclidean distance from each row of x to its nearest row of ref."""
    return torch.cat([torch.cdist(x[i : i + chunk], ref).min(1).values for i in range(0, x.shape[0], chunk)])


def q(x: torch.Tensor, at=(0.1, 0.5, 0.9)) -> list[float]:
    return [float(f"{v:.4g}") for v in torch.quantile(x.double(), torch.tensor(at, dtype=torch.float64))]


def measure(
    support, mu: float, obs: torch.Tensor, demo_scaled: torch.Tensor
) -> tuple[dict, torch.Tensor, torch.Tensor]:
    """The set's figures, and per state its distance to D_E and its indicator at the run's mu."""
    with torch.no_grad():
        err = support.prediction_error(obs)
        dist = nearest(support._scaled(obs), demo_scaled)
    out = {"states": int(obs.shape[0]), "error_q10_50_90": q(err), "nearest_demo_q10_50_90": q(dist)}
    for f in MU_FACTORS:
        out[f"support_mean_mu_x{f}"] = round(float(torch.exp(-mu * f * err).mean()), 4)
    return out, dist, torch.exp(-mu * err)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", action="append", required=True, help="a DAC checkpoint directory (repeatable)")
    p.add_argument("--states", type=int, default=2000, help="states of each set")
    a = p.parse_args()
    from harness import restore  # the DAC algorithm of a checkpoint, its state restored

    torch.set_num_threads(1)
    out = {}
    for path in a.checkpoint:
        algo, tensors, meta = restore(path)
        support, mu = algo.support, float(algo.cfg.mu)
        g = torch.Generator().manual_seed(0)
        demo_all = tensors["demos.obs"]
        with torch.no_grad():
            demo_scaled = support._scaled(demo_all)
            label = support.label(demo_scaled).flatten()
        demo = demo_all[torch.randperm(demo_all.shape[0], generator=g)[: a.states]]
        size = int(tensors["replay.meta"][1])
        sets = {
            "demonstrations": demo,
            "replay_first": tensors["replay.obs"][: min(a.states, size)],
            "replay_latest": tensors["replay.obs"][max(0, size - a.states) : size],
        }
        std = support.obs_std if support.normalize else demo_all.std(0)
        for sigma in NOISE:
            sets[f"demonstrations_noise_{sigma:g}sd"] = demo + sigma * std * torch.randn(demo.shape, generator=g)
        measured = {k: measure(support, mu, v, demo_scaled) for k, v in sets.items()}
        res = {
            "task": meta["task"],
            "seed": meta["seed"],
            "env_step": int(meta["counters"][0]),
            "mu": mu,
            "label_output_std_on_demos": round(float(label.std()), 5),
            "sets": {k: m[0] for k, m in measured.items()},
        }
        # the agent's latest states by their distance to D_E (quartiles), the indicator in each
        _, d, ind = measured["replay_latest"]
        edges = torch.quantile(d.double(), torch.tensor([0.0, 0.25, 0.5, 0.75, 1.0], dtype=torch.float64))
        res["replay_latest_by_distance"] = [
            {
                "distance": [round(float(lo), 3), round(float(hi), 3)],
                "support_mean": round(float(ind[(d >= lo) & (d <= hi)].mean()), 4),
            }
            for lo, hi in zip(edges[:-1], edges[1:])
        ]
        out[path] = res
        print(
            f"{path} ({meta['task']} seed {meta['seed']}, step {res['env_step']}, mu {mu:g}; label network "
            f"output std on D_E {res['label_output_std_on_demos']:.4g}):"
        )
        print(
            f"  {'states':34s} {'error q10/50/90':>28s} {'support mu x1 / x10 / x100':>28s} "
            f"{'nearest demo q10/50/90':>24s}"
        )
        for k, r in res["sets"].items():
            sup = " / ".join(f"{r[f'support_mean_mu_x{f}']:.3f}" for f in MU_FACTORS)
            print(f"  {k:34s} {str(r['error_q10_50_90']):>28s} {sup:>28s} {str(r['nearest_demo_q10_50_90']):>24s}")
        print(
            "  agent's latest states by distance to D_E (quartiles): "
            + "; ".join(
                f"{b['distance'][0]:.2f}-{b['distance'][1]:.2f}: {b['support_mean']:.3f}"
                for b in res["replay_latest_by_distance"]
            )
        )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
