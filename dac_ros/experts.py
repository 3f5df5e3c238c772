"""Expert demonstrators: SAC trained on the dense reward of a task, checkpointed and resumable across
sessions, keeping the checkpoint whose evaluated return is closest to the paper's demonstration quality
(Table 1). One command per task (re)produces an expert:

    python -m dac_ros.experts --task Hopper-v5            # resumes runs/experts/Hopper-v5 if present

Outputs in runs/experts/<task>/: `train/` (resumable trainer checkpoint), `best/` (TrainingCore checkpoint
of the chosen expert), `best.json` (its evaluated return, step, seed, commit), `evaluations.csv`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from dac_ros.config import RunConfig, task_spec
from dac_ros.evaluation import EvaluationRecord
from dac_ros.trainer import InProcessTrainer

POLICY_PREFIX = "module.policy."
"""Key prefix of the policy's tensors in a TrainingCore checkpoint (all an expert needs to act)."""

# Budgets and network sizes per task (experts need not follow Section 5.1's architecture; smaller
# networks train faster on this 2-core machine).
EXPERT_SETTINGS = {
    "Hopper-v5": dict(steps=400_000, hidden=(128, 128)),
    "HalfCheetah-v5": dict(steps=600_000, hidden=(128, 128)),
    "Walker2d-v5": dict(steps=600_000, hidden=(128, 128)),
    "Ant-v5": dict(steps=800_000, hidden=(128, 128)),
    "Humanoid-v5": dict(steps=1_500_000, hidden=(256, 256)),
    "InvertedPendulum-v5": dict(steps=20_000, hidden=(64, 64)),
}


def train_expert(task: str, out: Path, seed: int = 0, steps: int | None = None, hidden=None,
                 eval_episodes: int = 5, threads: int = 0, progress: bool = True,
                 stop_within: float = 0.0) -> dict:
    """Train until the budget, or (stop_within > 0) until an evaluation lands within that fraction of
    Table 1's demonstration return; the run stays resumable either way."""
    spec = task_spec(task)
    settings = EXPERT_SETTINGS.get(task, dict(steps=300_000, hidden=(256, 256)))
    steps = steps or settings["steps"]
    hidden = tuple(hidden or settings["hidden"])
    if threads:
        torch.set_num_threads(threads)
    out.mkdir(parents=True, exist_ok=True)
    best_file = out / "best.json"
    best = json.loads(best_file.read_text()) if best_file.exists() else None
    run = RunConfig(task=task, algorithm="sac", seed=seed, total_steps=steps, reward_delay=1,
                    eval_interval=10_000, eval_episodes=eval_episodes, results=str(out / "evaluations.csv"),
                    checkpoint_dir=str(out / "train"), checkpoint_interval=20_000,
                    algo={"hidden": hidden, "warmup_steps": 5000})
    holder: dict = {}

    def on_evaluation(e: EvaluationRecord) -> None:
        nonlocal best
        gap = abs(e.mean_return - spec.demo_quality)
        if best is None or gap < best["gap"]:
            trainer = holder["trainer"]
            trainer.core.save(out / "best")
            best = {"task": task, "env_step": e.env_step, "mean_return": e.mean_return,
                    "std_return": e.std_return, "returns": e.returns, "gap": gap, "seed": seed,
                    "target": spec.demo_quality, "commit": trainer.commit, "hidden": list(hidden)}
            best_file.write_text(json.dumps(best, indent=1))
            print(f"expert {task}: new best at step {e.env_step}: {e.mean_return:.1f} "
                  f"(target {spec.demo_quality})", flush=True)
        if stop_within > 0 and gap <= stop_within * spec.demo_quality:
            holder["trainer"].request_stop()

    trainer = InProcessTrainer(run, on_evaluation=on_evaluation, progress=progress)
    holder["trainer"] = trainer
    trainer.train()
    return best or {}


def export_policy(src: Path, dst: Path) -> dict:
    """Copy only the policy tensors of the TrainingCore checkpoint `src` (no replay, no optimisers: a few
    hundred KB instead of the replay's hundreds of MB) to `dst`, with `best.json` beside it, so that a bag
    regenerates from the repository alone (scripts/make_demo_bag.py --checkpoint dst)."""
    from safetensors import safe_open
    from safetensors.torch import save_file

    from dac_ros.checkpoint import STATE, TENSORS, CheckpointError

    if not (src / TENSORS).is_file() or not (src / STATE).is_file():
        raise CheckpointError(f"{src}: not a TrainingCore checkpoint (needs {TENSORS} and {STATE})")
    state = json.loads((src / STATE).read_text())
    with safe_open(str(src / TENSORS), framework="pt") as f:
        tensors = {k: f.get_tensor(k).contiguous() for k in f.keys() if k.startswith(POLICY_PREFIX)}
    if not tensors:
        raise CheckpointError(f"{src}: no {POLICY_PREFIX}* tensors")
    dst.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(dst / TENSORS))
    slim = {k: state[k] for k in ("task", "algorithm", "seed", "config", "counters", "dims", "extra") if k in state}
    slim["note"] = "policy tensors only of the SAC expert's TrainingCore checkpoint (no replay, no optimisers)"
    (dst / STATE).write_text(json.dumps(slim, indent=1))
    best = src.parent / "best.json"
    if best.is_file():
        (dst.parent / "best.json").write_text(best.read_text())
    return slim


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=0, help="override the task's budget")
    p.add_argument("--out", default="", help="default runs/experts/<task>")
    p.add_argument("--threads", type=int, default=0)
    p.add_argument("--eval-episodes", type=int, default=5)
    p.add_argument("--stop-within", type=float, default=0.0, metavar="FRAC",
                   help="stop once an evaluation is within FRAC of Table 1's return (0: run the whole budget)")
    p.add_argument("--export", default="", metavar="DIR",
                   help="do not train: copy the policy tensors of <out>/best to DIR (e.g. bags/experts/<task>/best)")
    a = p.parse_args(argv)
    out = Path(a.out or f"runs/experts/{a.task}")
    if a.export:
        print(json.dumps(export_policy(out / "best", Path(a.export))["counters"]))
        return 0
    best = train_expert(a.task, out, a.seed, a.steps or None, eval_episodes=a.eval_episodes, threads=a.threads,
                        stop_within=a.stop_within)
    print(json.dumps(best))
    return 0


if __name__ == "__main__":
    sys.exit(main())
