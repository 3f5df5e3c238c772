"""Why DAC's policy std collapses: the discriminator's log-ratio estimate against the policy's exact
log-density, on a trained run's own states (its checkpoint).

Eq. 13 differentiates ind(s) * log D/(1-D) through the reparameterised action a = f_theta(eps; s). With D
optimal, log D/(1-D) = log pi(a|s) - log pi_E(a|s), and the path gradient of its log pi part is what holds
the policy's entropy up: for u = mean + std * eps, d/d(log std) E[log pi(f(eps))] = -1 comes entirely
through grad_u log pi(u) = -(u - mean)/std^2 (the score term has mean zero). That gradient grows as 1/std;
a discriminator (a smooth MLP of (s, a)) cannot follow it once the policy is narrow, and then nothing in
Eq. 13 resists a further narrowing. This script measures, for states of the run's replay (the most recent
ones) and of D_E, with K policy samples each:
  - log std of the policy (pre-tanh), the exact log pi(a|s) of its samples, and D's logit at them;
  - |grad_u logit| against |grad_u log pi| (exact) and their cosine, per pre-tanh action.
If D's logit tracked log pi - log pi_E, the logit would be at least log pi minus the largest log pi_E the
expert's spread allows, and its u-gradient would carry the -(u - mean)/std^2 part.

Usage:
    .venv/bin/python benchmarks/diagnostics/diagnose_log_ratio.py --checkpoint study_state/Hopper-v5/dac_s0/ckpt
        [--checkpoint ...] [--states 2000] [--samples 16]
Last line: one JSON object (per checkpoint: the figures above on replay and demonstration states).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))


def measure(algo, obs: torch.Tensor, samples: int, generator: torch.Generator) -> dict:
    policy, disc = algo.policy, algo.discriminator
    obs = obs.repeat_interleave(samples, 0)
    with torch.no_grad():
        mean, log_std = policy._dist_params(obs)
        ind = algo.support(obs, algo.cfg.mu)
    eps = torch.randn(mean.shape, generator=generator).requires_grad_(True)
    std = log_std.exp()
    # the policy's own sample: a = f(eps; s), its exact log pi(a|s); u = mean + std * eps, so d/du = (d/deps) / std
    actions, log_pi, _, _ = policy.sample(obs, eps=eps)
    logit = disc(obs, actions)
    g_log_pi, g_logit = (torch.autograd.grad(y.sum(), eps, retain_graph=True)[0] / std for y in (log_pi, logit))
    cos = torch.nn.functional.cosine_similarity(g_logit, g_log_pi, dim=-1)
    q = lambda x: [round(float(v), 4) for v in torch.quantile(x.float(), torch.tensor([0.1, 0.5, 0.9]))]  # noqa: E731
    return {
        "states": int(obs.shape[0] // samples),
        "samples": samples,
        "log_std_q10_50_90": q(log_std.flatten()),
        "log_pi_q10_50_90": q(log_pi.detach()),
        "logit_q10_50_90": q(logit.detach()),
        "support_mean": round(float(ind.mean()), 4),
        "grad_log_pi_norm_median": round(float(g_log_pi.norm(dim=-1).median()), 4),
        "grad_logit_norm_median": round(float(g_logit.norm(dim=-1).median()), 4),
        "grad_ratio_median": round(float((g_logit.norm(dim=-1) / g_log_pi.norm(dim=-1)).median()), 6),
        "cosine_median": round(float(cos.median()), 4),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", action="append", required=True, help="a DAC checkpoint directory (repeatable)")
    p.add_argument("--states", type=int, default=2000, help="states of each kind (the replay's latest, D_E's)")
    p.add_argument("--samples", type=int, default=16, help="policy samples per state")
    a = p.parse_args()
    from harness import restore  # the DAC algorithm of a checkpoint, its state restored

    out = {}
    for path in a.checkpoint:
        algo, tensors, meta = restore(path)
        step = int(meta["counters"][0])
        size = int(tensors["replay.meta"][1])
        recent = tensors["replay.obs"][max(0, size - a.states) : size]
        demo = tensors["demos.obs"][
            torch.randperm(tensors["demos.obs"].shape[0], generator=torch.Generator().manual_seed(0))[: a.states]
        ]
        g = torch.Generator().manual_seed(0)
        res = {
            "task": meta["task"],
            "seed": meta["seed"],
            "env_step": step,
            "replay": measure(algo, recent, a.samples, g),
            "demonstrations": measure(algo, demo, a.samples, g),
        }
        with torch.no_grad():  # D on the expert's own actions at D_E's states, for scale
            res["demonstrations"]["logit_expert_actions_median"] = round(
                float(algo.discriminator(tensors["demos.obs"], tensors["demos.actions"]).median()), 4
            )
        out[path] = res
        print(f"{path} ({meta['task']} seed {meta['seed']}, step {step}):")
        for kind in ("replay", "demonstrations"):
            r = res[kind]
            print(
                f"  {kind:14s} log std {r['log_std_q10_50_90']}  log pi {r['log_pi_q10_50_90']}  "
                f"logit {r['logit_q10_50_90']}  support {r['support_mean']}"
            )
            print(
                f"  {'':14s} |grad_u log pi| {r['grad_log_pi_norm_median']:.4g}  |grad_u logit| "
                f"{r['grad_logit_norm_median']:.4g}  ratio {r['grad_ratio_median']:.3g}  cosine {r['cosine_median']}"
            )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
