"""Expert demonstrators: SAC trained on the dense reward of a task, checkpointed and resumable across
sessions, keeping the checkpoint whose evaluated return is closest to the paper's demonstration quality
(Table 1). One command per task (re)produces an expert:

    python -m dac_ros.experiments.experts --task Hopper-v5            # resumes runs/experts/Hopper-v5 if present

Outputs in runs/experts/<task>/: `train/` (resumable trainer checkpoint), `best/` (TrainingCore checkpoint
of the chosen expert), `best.json` (its evaluated return, step, seed, commit), `evaluations.csv` (the
deterministic evaluation protocol) and `sampled_evaluations.csv`.

Which checkpoint is "closest" (`--select`): `sampled` (default) measures each evaluation point by the
return of episodes whose actions are sampled from the policy, which is how scripts/make_demo_bag.py
records the demonstrations, so the chosen expert's bag lands near Table 1. `deterministic` measures the
policy mean, as the evaluation protocol does (the Hopper and HalfCheetah experts were chosen that way).
A sampling expert falls more often than its mean: the Walker2d expert chosen at a deterministic 2534.0
recorded a bag of mean 2109.8 (-13.2% of Table 1).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from dac_ros.config import RunConfig, task_spec
from dac_ros.envs import env_spec, make_env
from dac_ros.run.actor import PolicyActor
from dac_ros.run.evaluation import EvaluationRecord, append_csv, drop_rows_after
from dac_ros.run.hooks import RunHooks
from dac_ros.run.trainer import InProcessTrainer
from dac_ros.weights import PolicyWeights

POLICY_PREFIX = "module.policy."
"""Key prefix of the policy's tensors in a TrainingCore checkpoint (all an expert needs to act)."""

# Budgets and network sizes per task (experts need not follow Section 5.1's architecture; smaller
# networks train faster on this 2-core machine).
SELECT_SEED = 424_242
"""Environment and sampling seed of the `sampled` selection episodes: the same at every evaluation point
(common random numbers across checkpoints), and apart from the rollout seeds of the shipped bags."""


def sampled_returns(task: str, weights: PolicyWeights, episodes: int, seed: int = SELECT_SEED) -> list[float]:
    """Dense returns of `episodes` complete episodes with actions sampled from the policy in `weights`, as
    scripts/make_demo_bag.py records them (episode i resets the environment with seed + i)."""
    env = make_env(task, reward_delay=1)
    try:
        actor = PolicyActor(env_spec(task), seed=seed)
        actor.load_weights(weights)
        returns = []
        for i in range(episodes):
            obs, _ = env.reset(seed=seed + i)
            total, done = 0.0, False
            while not done:
                obs, reward, terminated, truncated, _ = env.step(actor.act(obs))
                total += float(reward)
                done = terminated or truncated
            returns.append(total)
        return returns
    finally:
        env.close()


def train_expert(
    task: str,
    out: Path,
    seed: int = 0,
    steps: int | None = None,
    hidden=None,
    eval_episodes: int = 5,
    threads: int = 0,
    progress: bool = True,
    stop_within: float = 0.0,
    select: str = "sampled",
    select_episodes: int = 25,
    eval_interval: int = 10_000,
) -> dict:
    """Train until the budget, or (stop_within > 0) until an evaluation point's measure (`select`: the
    sampled or the deterministic return) lands within that fraction of Table 1's demonstration return;
    the run stays resumable either way."""
    if select not in ("sampled", "deterministic"):
        raise ValueError(f"select must be 'sampled' or 'deterministic', not {select!r}")
    spec = task_spec(task)
    spec = task_spec(task)  # the expert's budget and size: tasks.TaskSpec
    steps = steps or spec.expert_steps
    hidden = tuple(hidden or spec.expert_hidden)
    if threads:
        torch.set_num_threads(threads)
    out.mkdir(parents=True, exist_ok=True)
    best_file = out / "best.json"
    best = json.loads(best_file.read_text()) if best_file.exists() else None
    chosen_by = best.get("select", "deterministic") if best is not None else select  # older files: deterministic
    if chosen_by != select:
        print(
            f"expert {task}: {best_file} was chosen by the {chosen_by} return; choosing anew by the {select} one",
            flush=True,
        )
        best = None
    run = RunConfig(
        task=task,
        algorithm="sac",
        seed=seed,
        total_steps=steps,
        reward_delay=1,
        eval_interval=eval_interval,
        eval_episodes=eval_episodes,
        results=str(out / "evaluations.csv"),
        checkpoint_dir=str(out / "train"),
        checkpoint_interval=20_000,
        algo={"hidden": hidden, "warmup_steps": 5000},
    )
    holder: dict = {}

    def on_evaluation(e: EvaluationRecord) -> None:
        nonlocal best
        trainer = holder["trainer"]
        commit = trainer.session.commit
        measure, sampled = e.mean_return, None
        if select == "sampled":
            returns = sampled_returns(task, trainer.core.weights(), select_episodes)
            sampled = EvaluationRecord(task, "sac", seed, e.env_step, e.policy_version, returns, commit)
            append_csv(out / "sampled_evaluations.csv", sampled)
            measure = sampled.mean_return
        gap = abs(measure - spec.demo_quality)
        if best is None or gap < best["gap"]:
            trainer.core.save(out / "best")
            best = {
                "task": task,
                "env_step": e.env_step,
                "mean_return": e.mean_return,
                "std_return": e.std_return,
                "returns": e.returns,
                "gap": gap,
                "seed": seed,
                "target": spec.demo_quality,
                "commit": commit,
                "hidden": list(hidden),
                "select": select,
            }
            if sampled is not None:
                best.update(
                    sampled_mean_return=sampled.mean_return,
                    sampled_std_return=sampled.std_return,
                    sampled_returns=sampled.returns,
                    sampled_seed=SELECT_SEED,
                )
            best_file.write_text(json.dumps(best, indent=1))
            print(
                f"expert {task}: new best at step {e.env_step}: {select} {measure:.1f} "
                f"(deterministic {e.mean_return:.1f}, target {spec.demo_quality})",
                flush=True,
            )
        if stop_within > 0 and gap <= stop_within * spec.demo_quality:
            trainer.request_stop()

    class Selection(RunHooks):
        def on_evaluation(self, record: EvaluationRecord) -> None:
            on_evaluation(record)

    trainer = InProcessTrainer(run, hooks=[Selection()], progress=progress)
    holder["trainer"] = trainer
    # as the trainer does for evaluations.csv: the resumed run measures the points past its checkpoint anew
    drop_rows_after(
        out / "sampled_evaluations.csv", task, "sac", seed, max((e.env_step for e in trainer.evaluations), default=0)
    )
    trainer.train()
    return best or {}


def export_policy(src: Path, dst: Path) -> dict:
    """Copy only the policy tensors of the TrainingCore checkpoint `src` (no replay, no optimisers: a few
    hundred KB instead of the replay's hundreds of MB) to `dst`, with `best.json` beside it, so that a bag
    regenerates from the repository alone (scripts/make_demo_bag.py --checkpoint dst)."""
    from safetensors import safe_open
    from safetensors.torch import save_file

    from dac_ros.run.checkpoint import STATE, TENSORS, CheckpointError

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
    p.add_argument(
        "--stop-within",
        type=float,
        default=0.0,
        metavar="FRAC",
        help="stop once an evaluation is within FRAC of Table 1's return (0: run the whole budget)",
    )
    p.add_argument(
        "--select",
        choices=("sampled", "deterministic"),
        default="sampled",
        help="measure each evaluation point by sampled-action episodes (as the bag records) or by "
        "the deterministic evaluation",
    )
    p.add_argument("--select-episodes", type=int, default=25, help="sampled episodes per evaluation point")
    p.add_argument(
        "--export",
        default="",
        metavar="DIR",
        help="do not train: copy the policy tensors of <out>/best to DIR (e.g. bags/experts/<task>/best)",
    )
    a = p.parse_args(argv)
    out = Path(a.out or f"runs/experts/{a.task}")
    if a.export:
        print(json.dumps(export_policy(out / "best", Path(a.export))["counters"]))
        return 0
    best = train_expert(
        a.task,
        out,
        a.seed,
        a.steps or None,
        eval_episodes=a.eval_episodes,
        threads=a.threads,
        stop_within=a.stop_within,
        select=a.select,
        select_episodes=a.select_episodes,
    )
    print(json.dumps(best))
    return 0


if __name__ == "__main__":
    sys.exit(main())
