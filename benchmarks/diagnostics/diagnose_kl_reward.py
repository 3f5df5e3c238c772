"""How much DAC's KL reward (Eq. 9: ind(s) * (M - log D/(1-D)), clipped to (0, M)) tells states apart, set
against the task's own reward, on a trained run's states (its checkpoint).

The study's learner statistics give the KL reward's mean over each replay batch only (0.77-0.92 on
HalfCheetah-v5 at 50k-200k), and the Fig. 2 ablation without it (`dac_no_kl_reward`) learns HalfCheetah-v5
as fast as DAC or faster. A reward that is nearly the same everywhere shifts every value by about the same
amount and so barely moves the greedy action; what shapes the policy is its spread over states and actions.
This script measures, for a DAC checkpoint (single seed, as the study writes them; the KL reward is
computed whether the run adds it or not, since the discriminator and the support estimate train in both):
  - the KL reward of K policy samples at each of the replay's latest states and of D_E's states: mean,
    quantiles, its std over states (of the per-state mean over the samples) and within a state (over the
    samples);
  - the task reward the critic sees per step (Eq. 10: alpha * r, with r the delayed reward as stored, paid
    every N steps), its mean and std over the same replay states;
  - the value each would add if paid forever (mean / (1 - gamma)).

Usage:
    .venv/bin/python benchmarks/diagnostics/diagnose_kl_reward.py --checkpoint study_state/HalfCheetah-v5/dac_s0/ckpt \
        [--checkpoint ...] [--states 4000] [--samples 16]
Last line: one JSON object (per checkpoint: the figures above).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))


def q(x: torch.Tensor, at=(0.1, 0.5, 0.9)) -> list[float]:
    return [round(float(v), 4) for v in torch.quantile(x.double().flatten(), torch.tensor(at, dtype=torch.float64))]


def kl_rewards(algo, obs: torch.Tensor, samples: int, generator: torch.Generator) -> torch.Tensor:
    """[states, samples]: the KL reward of Eq. 9 (`DAC.kl_reward`) at each state for `samples` policy actions."""
    rep = obs.repeat_interleave(samples, 0)
    with torch.no_grad():
        actions, _, _, _ = algo.policy.sample(rep, generator=generator)
        reward = algo.kl_reward(algo.support_indicator(rep), algo.discriminator(rep, actions))
    return reward.reshape(obs.shape[0], samples)


def spread(r: torch.Tensor) -> dict:
    return {
        "mean": round(float(r.mean()), 4),
        "q10_50_90": q(r),
        "std_over_states": round(float(r.mean(1).std()), 4),
        "std_within_state": round(float(r.std(1).mean()), 4),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", action="append", required=True, help="a DAC checkpoint directory (repeatable)")
    p.add_argument("--states", type=int, default=4000, help="states of each kind (the replay's latest, D_E's)")
    p.add_argument("--samples", type=int, default=16, help="policy samples per state")
    a = p.parse_args()
    from harness import restore  # the DAC algorithm of a checkpoint, its state restored

    torch.set_num_threads(1)
    out = {}
    for path in a.checkpoint:
        algo, tensors, meta = restore(path)
        cfg = algo.cfg
        g = torch.Generator().manual_seed(0)
        size = int(tensors["replay.meta"][1])
        latest = slice(max(0, size - a.states), size)
        demo = tensors["demos.obs"][torch.randperm(tensors["demos.obs"].shape[0], generator=g)[: a.states]]
        task_reward = cfg.alpha * tensors["replay.rewards"][latest].double()
        res = {
            "task": meta["task"],
            "seed": meta["seed"],
            "env_step": int(meta["counters"][0]),
            "M": cfg.M,
            "alpha": cfg.alpha,
            "gamma": cfg.gamma,
            "use_kl_reward": bool(meta.get("config", {}).get("use_kl_reward", cfg.use_kl_reward)),
            "kl_reward_replay_latest": spread(kl_rewards(algo, tensors["replay.obs"][latest], a.samples, g)),
            "kl_reward_demonstrations": spread(kl_rewards(algo, demo, a.samples, g)),
            "task_reward_per_step": {
                "mean": round(float(task_reward.mean()), 4),
                "std": round(float(task_reward.std()), 4),
                "nonzero_fraction": round(float((task_reward != 0).double().mean()), 4),
            },
        }
        horizon = 1.0 / (1.0 - cfg.gamma)
        res["value_if_paid_forever"] = {
            "kl_reward": round(res["kl_reward_replay_latest"]["mean"] * horizon, 2),
            "task_reward": round(res["task_reward_per_step"]["mean"] * horizon, 2),
        }
        out[path] = res
        kl, dm, tr = res["kl_reward_replay_latest"], res["kl_reward_demonstrations"], res["task_reward_per_step"]
        print(
            f"{path} ({meta['task']} seed {meta['seed']}, step {res['env_step']}, use_kl_reward "
            f"{res['use_kl_reward']}, M {cfg.M:g}, alpha {cfg.alpha:g}, gamma {cfg.gamma:g}):"
        )
        for name, r in (("replay's latest states", kl), ("demonstrated states", dm)):
            print(
                f"  KL reward at the {name:22s}: mean {r['mean']:.3f}, q10/50/90 {r['q10_50_90']}, std over "
                f"states {r['std_over_states']:.3f}, within a state {r['std_within_state']:.3f}"
            )
        print(
            f"  task reward alpha * r per step (delayed, as stored): mean {tr['mean']:.3f}, std {tr['std']:.3f}, "
            f"nonzero in {tr['nonzero_fraction']:.3f} of steps"
        )
        v = res["value_if_paid_forever"]
        print(
            f"  value if paid forever (mean / (1 - gamma)): KL reward {v['kl_reward']:.1f}, task reward "
            f"{v['task_reward']:.1f}"
        )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
