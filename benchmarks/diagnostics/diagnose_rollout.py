"""What a trained policy does in its task: deterministic episodes of a checkpoint's policy, each MuJoCo reward
term summed, and how the episode ended.

The study's evaluation CSVs hold the true return only. Where a curve does something unexpected (Ant-v5's
on-policy curves fall below the return of standing still as training goes on), the return alone cannot tell
a policy that falls over early from one that walks but pays for it in control cost. This script rolls out
the policy of one or more checkpoints (any algorithm; single-seed checkpoints, as the study writes them)
in the undelayed task, as the evaluation does (deterministic actions, the evaluation's reset seeds), and
prints per checkpoint the mean over episodes of: the episode length and whether it terminated, the return,
the sum of each reward term the environment reports in `info` (`reward_forward`, `reward_ctrl`,
`reward_contact`, `reward_survive`, ...; `terms_minus_return` checks that they add up to the return), the
distance travelled along x, and the mean squared action.

Usage:
    .venv/bin/python benchmarks/diagnostics/diagnose_rollout.py --checkpoint study_state/Ant-v5/gail_s0/ckpt \
        [--checkpoint ...] [--episodes 5] [--label NAME ...]
Last line: one JSON object (per checkpoint label: the means above and the per-episode values).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))


def restore(path: str):
    """The algorithm of a single-seed checkpoint (eager, on the CPU), its state restored."""
    from dac_ros.algos import ALGORITHMS
    from dac_ros.config import config_for
    from dac_ros.envs import env_spec
    from dac_ros.run.checkpoint import load_checkpoint

    tensors, meta = load_checkpoint(path)
    name, task = meta["algorithm"], meta["task"]
    if name not in ALGORITHMS:
        raise SystemExit(f"diagnose_rollout: {path}: unknown algorithm {name!r}")
    algo = ALGORITHMS[name](
        env_spec(task), config_for(name, task, {"device": "cpu", "compile": False}), seed=int(meta.get("seed", 0))
    )
    algo.load_state_dict(tensors, meta)
    return algo, meta


def rollout(algo, task: str, episodes: int, seed: int) -> list[dict]:
    """Deterministic episodes of `algo`'s policy in the undelayed task, reset as the evaluation resets."""
    import gymnasium as gym

    env = gym.make(task)
    out = []
    for k in range(episodes):
        obs, _ = env.reset(seed=10_000_019 + 1_000 * seed + k)  # the evaluation's first round's seeds
        x0 = float(env.unwrapped.data.qpos[0])
        terms: dict[str, float] = {}
        ret, length, sq, terminated, truncated = 0.0, 0, 0.0, False, False
        while not (terminated or truncated):
            with torch.no_grad():
                a, _ = algo.policy(torch.as_tensor(np.asarray(obs, np.float32)).unsqueeze(0), deterministic=True)
            a = a.squeeze(0).numpy()
            obs, r, terminated, truncated, info = env.step(a)
            ret += float(r)
            length += 1
            sq += float(np.mean(np.square(a)))
            for key, v in info.items():
                if key.startswith("reward_") and np.isscalar(v):
                    terms[key] = terms.get(key, 0.0) + float(v)
        # the reported terms should add up to the return (a check of what the rows below mean)
        terms["terms_minus_return"] = sum(terms.values()) - ret if terms else float("nan")
        out.append(
            {
                "length": length,
                "terminated": bool(terminated),
                "return": ret,
                "x_travelled": float(env.unwrapped.data.qpos[0]) - x0,
                "mean_sq_action": sq / max(length, 1),
                **terms,
            }
        )
    env.close()
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", action="append", required=True, help="a single-seed checkpoint folder")
    p.add_argument("--label", action="append", default=[], help="a name per checkpoint (default: its path)")
    p.add_argument("--episodes", type=int, default=5)
    a = p.parse_args(argv)
    if a.label and len(a.label) != len(a.checkpoint):
        p.error(f"{len(a.label)} --label for {len(a.checkpoint)} --checkpoint")
    labels = a.label or a.checkpoint
    torch.set_num_threads(1)
    result = {}
    for label, path in zip(labels, a.checkpoint):
        algo, meta = restore(path)
        eps = rollout(algo, meta["task"], a.episodes, int(meta.get("seed", 0)))
        keys = [k for k in eps[0] if k != "terminated"]
        mean = {k: float(np.mean([e[k] for e in eps])) for k in keys}
        mean["terminated"] = float(np.mean([e["terminated"] for e in eps]))
        counters = meta.get("counters") or [None]
        result[label] = {
            "task": meta["task"],
            "algorithm": meta["algorithm"],
            "seed": meta.get("seed"),
            "env_step": counters[0],
            "mean": mean,
            "episodes": eps,
        }
        print(
            f"{label}: {meta['algorithm']} {meta['task']} seed {meta.get('seed')} after {counters[0]} transitions, "
            f"{a.episodes} deterministic episodes"
        )
        for k in keys + ["terminated"]:
            print(f"  {k:>16} {mean[k]:10.3f}   per episode: " + " ".join(f"{e[k]:.4g}" for e in eps))
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
