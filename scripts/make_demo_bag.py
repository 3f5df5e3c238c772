"""Record a demonstration bag D_E (Section 5.1: 25 expert trajectories, 240 for Humanoid) by rolling out an
expert checkpoint in process, through the same SimLoop the sim node runs: the recorded `reward` is the
delayed (sparse) one the learner may use, `true_reward` the dense one; trajectories are complete episodes.

Usage:
    python scripts/make_demo_bag.py --task Hopper-v5 --checkpoint runs/experts/Hopper-v5/best --out bags/hopper
    python scripts/make_demo_bag.py --task InvertedPendulum-v5 --random --trajectories 3 --out /tmp/ip_random
    python scripts/make_demo_bag.py --task Hopper-v5 --from-recording runs/live_rec --out bags/hopper_live
The last one turns a live recording (`dac-bag record /dac/transitions` of sim + actor nodes running the
expert, bags/README.md) into a demonstration bag: its first N complete trajectories, on /dac/demonstrations.

Needs first: an expert checkpoint, i.e. a TrainingCore checkpoint of a SAC expert
(`python -m dac_ros.experiments.experts --task Hopper-v5` writes runs/experts/Hopper-v5/best). `--random` needs none
(a uniform-random policy, for smoke tests). bags/README.md lists the command behind each shipped bag.

The expert acts stochastically by default (actions sampled from its policy), as the paper's experts did:
its demonstrations came from the stochastic policies released with GAIL, and Table 1's demonstration
quality is the return of those sampled trajectories. `--deterministic` uses the policy mean instead.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from dac_ros.bags import (
    BagError,
    bag_info,
    format_info,
    read_demonstrations,
    read_transitions,
    validate_transitions,
    write_demonstration_bag,
)
from dac_ros.config import RunConfig, config_for, task_spec
from dac_ros.envs import EnvSpec
from dac_ros.experiments.experts import POLICY_PREFIX
from dac_ros.run.actor import PolicyActor
from dac_ros.run.checkpoint import STATE, TENSORS, CheckpointError
from dac_ros.run.evaluation import current_commit
from dac_ros.run.simloop import SimLoop
from dac_ros.weights import PolicyWeights, WeightsError


def load_expert(task: str, checkpoint: str | Path, spec: EnvSpec, seed: int) -> tuple[PolicyActor, dict]:
    """A PolicyActor holding the policy of the TrainingCore checkpoint `checkpoint`, and its provenance.

    Only the policy tensors are read from the safetensors file (an expert checkpoint also holds its replay
    buffer, gigabytes for Humanoid); the network is rebuilt from the checkpoint's own config."""
    from safetensors import safe_open

    from dac_ros.algos import ALGORITHMS

    path = Path(checkpoint)
    if not (path / TENSORS).is_file() or not (path / STATE).is_file():
        raise CheckpointError(f"{path}: not a TrainingCore checkpoint (needs {TENSORS} and {STATE})")
    state = json.loads((path / STATE).read_text())
    algorithm = state.get("algorithm", "")
    if state.get("task") != task:
        raise CheckpointError(f"{path}: an expert for {state.get('task')!r}, not {task!r}")
    obs_dim, act_dim = spec.obs_dim, spec.act_dim
    if state.get("dims") != [obs_dim, act_dim]:
        raise CheckpointError(f"{path}: dims {state.get('dims')}, {task} has {[obs_dim, act_dim]}")
    if algorithm not in ALGORITHMS:
        raise CheckpointError(f"{path}: unknown algorithm {algorithm!r}")
    overrides = {k: tuple(v) if isinstance(v, list) else v for k, v in state.get("config", {}).items()}
    overrides.update(replay_size=1, device="cpu")  # acting only: no replay, no GPU
    cfg = config_for(algorithm, task, overrides)
    algo = ALGORITHMS[algorithm](spec, cfg, seed)
    try:
        with safe_open(str(path / TENSORS), framework="pt") as f:
            policy_state = {k[len(POLICY_PREFIX) :]: f.get_tensor(k) for k in f.keys() if k.startswith(POLICY_PREFIX)}
        algo.policy.load_state_dict(policy_state)
    except (RuntimeError, OSError, ValueError) as e:
        raise CheckpointError(f"{path}: policy tensors do not fit a {algorithm} policy {cfg.hidden} ({e})") from None
    counters = state.get("counters", [0, 0])
    layout, data = algo.policy_state()
    actor = PolicyActor(spec, seed=seed)
    actor.load_weights(PolicyWeights(1, algorithm, task, obs_dim, act_dim, layout, data, int(counters[1])))
    best = path.parent / "best.json"  # written beside best/ by dac_ros.experiments.experts
    evaluated = json.loads(best.read_text()) if best.is_file() else {}
    provenance = {
        "expert_checkpoint": str(path),
        "expert_algorithm": algorithm,
        "expert_seed": state.get("seed"),
        "checkpoint_step": int(counters[0]),
        "checkpoint_update_step": int(counters[1]),
        "expert_hidden": list(cfg.hidden),
        "expert_commit": state.get("extra", {}).get("commit") or evaluated.get("commit", "unknown"),
    }
    if evaluated:
        provenance["expert_evaluated_return"] = evaluated.get("mean_return")
    return actor, provenance


def record(
    task: str,
    trajectories: int,
    seed: int = 0,
    reward_delay: int = 10,
    checkpoint: str | None = None,
    deterministic: bool = False,
    actor_id: str = "expert",
    progress: bool = True,
):
    """Roll out `trajectories` complete episodes; returns (transitions, metadata, step period in ns)."""
    loop = SimLoop(
        task,
        seed=seed,
        reward_delay=reward_delay,
        total_steps=10**12,
        warmup_steps=0,
        eval_interval=0,
        eval_episodes=0,
        actor_id=actor_id,
        algorithm="expert",
    )
    if checkpoint:
        actor, provenance = load_expert(task, checkpoint, loop.spec, seed=seed)
        policy = "deterministic (policy mean)" if deterministic else "stochastic (actions sampled from the policy)"
    else:
        actor, provenance = PolicyActor(loop.spec, seed=seed), {}
        policy = "uniform random (no expert)"
    transitions, returns, delayed, lengths = [], [], [], []
    t0 = time.perf_counter()
    while len(returns) < trajectories:
        req = loop.request()
        action = actor.act(req.obs, deterministic=deterministic, warmup=actor.policy is None)
        out = loop.feed(action, actor.version)
        transitions.append(out.transition)
        if out.episode is not None:
            returns.append(out.episode.true_return)
            delayed.append(out.episode.delayed_return)
            lengths.append(out.episode.length)
            if progress:
                print(
                    f"trajectory {len(returns)}/{trajectories}: {lengths[-1]} steps, return {returns[-1]:.1f} "
                    f"({time.perf_counter() - t0:.0f} s)",
                    file=sys.stderr,
                    flush=True,
                )
    spec = task_spec(task)
    metadata = {
        "task": task,
        "recorder": "scripts/make_demo_bag.py",
        "commit": current_commit(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "rollout_seed": seed,
        "reward_delay": reward_delay,
        "policy": policy,
        "actor_id": actor_id,
        "expert_returns": [round(r, 6) for r in returns],
        "expert_delayed_returns": [round(r, 6) for r in delayed],
        "trajectory_lengths": lengths,
        "table1_demo_quality": spec.demo_quality,
        **provenance,
    }
    step_period_ns = int(round(loop.env.unwrapped.dt * 1e9))  # simulated time between steps
    return transitions, metadata, step_period_ns


def from_recording(task: str, bag: str | Path, trajectories: int):
    """The first `trajectories` complete trajectories of a recorded bag (any Transition topic), with their
    provenance; returns (transitions, metadata, step period in ns) like `record`."""
    from dac_ros.envs import make_env

    read_demonstrations(bag, task=task)  # WrongTaskError/BagError for a recording of something else
    transitions = read_transitions(bag)
    complete = validate_transitions(transitions, str(bag)).complete
    if len(complete) < trajectories:
        raise BagError(f"{bag}: {len(complete)} complete trajectories, {trajectories} wanted")
    kept = complete[:trajectories]
    source = bag_info(bag)
    metadata = {
        "task": task,
        "recorder": "scripts/make_demo_bag.py --from-recording",
        "commit": current_commit(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "source_bag": str(bag),
        "source_custom_data": source["custom_data"],
        "source_commit": source["custom_data"].get("commit", "unknown"),
        "expert_returns": [round(t.true_return, 6) for t in kept],
        "expert_delayed_returns": [round(t.delayed_return, 6) for t in kept],
        "trajectory_lengths": [t.length for t in kept],
        "actor_ids": sorted({t.actor_id for t in kept}),
        "policy_versions": sorted({transitions[i].policy_version for t in kept for i in t.indices}),
        "table1_demo_quality": task_spec(task).demo_quality,
    }
    env = make_env(task, 1)
    period = int(round(env.unwrapped.dt * 1e9))
    env.close()
    return [transitions[i] for t in kept for i in t.indices], metadata, period


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", required=True)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="TrainingCore checkpoint directory of the expert")
    src.add_argument("--random", action="store_true", help="uniform-random actions (smoke tests only)")
    src.add_argument("--from-recording", metavar="BAG", help="a live recording of the expert (dac-bag record)")
    p.add_argument("--out", required=True, help="bag directory to create")
    p.add_argument("--trajectories", type=int, default=0, help="default: the task's count (Section 5.1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the environment resets and the expert's sampling")
    p.add_argument("--reward-delay", type=int, default=RunConfig().reward_delay, help="N of the delayed reward")
    p.add_argument("--deterministic", action="store_true", help="act with the policy mean instead of sampling")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--quiet", action="store_true")
    a = p.parse_args(argv)
    try:
        n = a.trajectories or task_spec(a.task).demo_trajectories
        if Path(a.out).exists() and not a.overwrite:
            raise FileExistsError(f"{a.out}: exists (pass --overwrite to replace it)")
        if a.from_recording:
            transitions, metadata, period = from_recording(a.task, a.from_recording, n)
        else:
            transitions, metadata, period = record(
                a.task, n, a.seed, a.reward_delay, a.checkpoint, a.deterministic, progress=not a.quiet
            )
        write_demonstration_bag(a.out, transitions, metadata, step_period_ns=period, overwrite=a.overwrite)
        print(format_info(bag_info(a.out)))
    except (ValueError, FileExistsError, CheckpointError, WeightsError, BagError) as e:
        print(f"make_demo_bag: error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
