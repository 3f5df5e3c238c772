"""In-process trainer: the sim loop, the actor and the training core of a run in one process, with no
DDS. Benchmarks, quick experiments and expert training use it; the learner node drives the same
TrainingCore over DDS, and in lockstep mode both produce the same transitions and evaluation returns.

Usage:
    dac-train --task Hopper-v5 --algorithm dac --demos bags/hopper --steps 100000 --seed 0 \
        --results runs/hopper_dac.csv --checkpoint-dir runs/ckpt/hopper_dac_s0
A run killed midway resumes from its checkpoint when started again with the same arguments.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

from dac_ros.actor import PolicyActor
from dac_ros.checkpoint import CheckpointError
from dac_ros.config import RunConfig, config_for, task_spec
from dac_ros.core import TrainingCore, numpy_rng_state, set_numpy_rng_state
from dac_ros.demos import load_demonstrations
from dac_ros.evaluation import EpisodeRecord, EvaluationRecord, append_csv, current_commit, drop_rows_after
from dac_ros.simloop import SimLoop


class InProcessTrainer:
    def __init__(self, run: RunConfig, on_evaluation: Callable[[EvaluationRecord], None] | None = None,
                 on_episode: Callable[[EpisodeRecord], None] | None = None, progress: bool = False,
                 logger=None):
        self.run = run
        task_spec(run.task)
        self.algo_cfg = config_for(run.algorithm, run.task, run.algo)
        self.loop = SimLoop(run.task, run.seed, run.reward_delay, run.total_steps, self.algo_cfg.warmup_steps,
                            run.eval_interval, run.eval_episodes, algorithm=run.algorithm)
        dims = (self.loop.obs_dim, self.loop.act_dim, self.loop.action_low, self.loop.action_high)
        self.core = TrainingCore(run.task, run.algorithm, *dims, seed=run.seed, algo_config=self.algo_cfg,
                                 weights_interval=run.weights_interval)
        self.actor = PolicyActor(run.task, *dims, seed=run.seed)
        self.actor.load_weights(self.core.weights())
        self.evaluations: list[EvaluationRecord] = []
        self.episodes: list[EpisodeRecord] = []
        self.on_evaluation, self.on_episode = on_evaluation, on_episode
        self.progress, self.logger = progress, logger
        self.commit = current_commit()
        self.last_checkpoint_step = 0
        self._stop = False
        # A resumed run keeps the demonstration set (and DAC's fitted support estimate) of its checkpoint,
        # as the learner node does: restoring first skips re-fitting the RND predictor only to overwrite it.
        if run.checkpoint_dir and (Path(run.checkpoint_dir) / "state.json").exists():
            self.restore(run.checkpoint_dir)
        if run.demos and self.core.demo_size == 0:
            demos = load_demonstrations(run.demos, self.loop.obs_dim, self.loop.act_dim, run.demo_trajectories,
                                        task=run.task)
            self.core.set_demonstrations(demos)
        elif self.core.needs_demonstrations:
            raise ValueError(f"{run.algorithm} needs demonstrations: set demos to a bag or .npz")

    # ---- one step of the sim-actor-learner cycle ------------------------------------------------
    def step(self) -> bool:
        """Advance by one request; False when the run is finished."""
        req = self.loop.request()
        if req is None:
            return False
        action = self.actor.act(req.obs, deterministic=req.evaluation, warmup=req.warmup)
        out = self.loop.feed(action, 0 if req.warmup else self.actor.version)
        if out.transition is not None:
            report = self.core.add_transition(out.transition)
            if report.weights is not None:
                self.actor.load_weights(report.weights)
            if self.logger is not None and report.stats is not None:
                self.logger.log_learner(self.core.update_steps, self.core.env_steps, report.stats,
                                        replay_size=len(self.core.algo.replay),
                                        policy_version=self.core.policy_version)
        if out.episode is not None:
            self.episodes.append(out.episode)
            if self.on_episode:
                self.on_episode(out.episode)
            if self.logger is not None:
                self.logger.log_episode(out.episode)
        if out.evaluation is not None:
            out.evaluation.commit = self.commit
            self.evaluations.append(out.evaluation)
            if self.run.results:
                append_csv(self.run.results, out.evaluation)
            if self.on_evaluation:
                self.on_evaluation(out.evaluation)
            if self.logger is not None:
                self.logger.log_evaluation(out.evaluation)
        if (self.run.checkpoint_dir and out.transition is not None and not self.loop.evaluating
                and self.loop.env_step - self.last_checkpoint_step >= self.run.checkpoint_interval):
            self.checkpoint(self.run.checkpoint_dir)
        return True

    def train(self, steps: int | None = None) -> list[EvaluationRecord]:
        """Run until `steps` more training transitions (or the end of the run)."""
        target = self.run.total_steps if steps is None else min(self.run.total_steps, self.loop.env_step + steps)
        self._stop = False  # a stop requested during an earlier call ended that call only
        bar = None
        if self.progress:
            from tqdm import tqdm

            bar = tqdm(total=self.run.total_steps, initial=self.loop.env_step, unit="step", dynamic_ncols=True,
                       desc=f"{self.run.algorithm} {self.run.task} s{self.run.seed}")
        t0, u0, shown = time.perf_counter(), self.core.update_steps, self.loop.env_step
        while self.loop.env_step < target or self.loop.evaluating:
            if self._stop and not self.loop.evaluating:
                break
            if not self.step():
                break
            if bar is not None and self.loop.env_step - shown >= 200:
                bar.update(self.loop.env_step - shown)
                shown = self.loop.env_step
                ups = (self.core.update_steps - u0) / max(time.perf_counter() - t0, 1e-9)
                last = self.evaluations[-1].mean_return if self.evaluations else float("nan")
                bar.set_postfix(eval=f"{last:.1f}", upd_s=f"{ups:.0f}")
        if bar is not None:
            bar.update(self.loop.env_step - shown)
            bar.close()
        if self.run.checkpoint_dir and not self.loop.evaluating:
            self.checkpoint(self.run.checkpoint_dir)
        return self.evaluations

    def request_stop(self) -> None:
        """End the running `train` call at the next step boundary outside an evaluation (the run stays
        resumable; a later `train` call continues)."""
        self._stop = True

    # ---- checkpoint / resume -------------------------------------------------------------------
    def checkpoint(self, path: str) -> None:
        extra_tensors = {"rng.actor_torch": self.actor.generator.get_state()}
        extra_state = {"sim": self.loop.state_dict(), "actor_rng": numpy_rng_state(self.actor.rng),
                       "evaluations": [e.row() for e in self.evaluations], "commit": self.commit}
        self.core.save(path, extra_tensors, extra_state)
        self.last_checkpoint_step = self.loop.env_step

    def restore(self, path: str) -> None:
        tensors, extra = self.core.load(path)
        try:
            self.loop.load_state_dict(extra["sim"])
            set_numpy_rng_state(self.actor.rng, extra["actor_rng"])
            self.actor.generator.set_state(tensors["rng.actor_torch"])
        except KeyError as e:
            raise CheckpointError(f"{path}: missing trainer state {e}") from None
        self.actor.version = 0
        self.actor.load_weights(self.core.weights())
        self.evaluations = [EvaluationRecord(r["task"], r["algorithm"], int(r["seed"]), int(r["env_step"]),
                                             int(r["policy_version"]), json.loads(r["returns"]), r["commit"])
                            for r in extra.get("evaluations", [])]
        self.last_checkpoint_step = self.loop.env_step
        if self.run.results:  # rows a killed predecessor wrote after this checkpoint: this run writes them anew
            last = max((e.env_step for e in self.evaluations), default=0)
            dropped = drop_rows_after(self.run.results, self.run.task, self.run.algorithm, self.run.seed, last)
            if dropped:
                print(f"{self.run.results}: dropped {dropped} row(s) past step {last}, written after the checkpoint "
                      f"this run resumes from", flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Train DAC or a baseline in-process (no DDS).")
    p.add_argument("--task", default="Hopper-v5")
    p.add_argument("--algorithm", default="dac")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--reward-delay", type=int, default=10)
    p.add_argument("--demos", default="")
    p.add_argument("--demo-trajectories", type=int, default=0)
    p.add_argument("--eval-interval", type=int, default=10_000)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--results", default="")
    p.add_argument("--checkpoint-dir", default="")
    p.add_argument("--checkpoint-interval", type=int, default=20_000)
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    p.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                   help="algorithm config overrides, e.g. warmup_steps=1000 use_kl_reward=false")
    a = p.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    from dac_ros.params import parse_overrides

    run = RunConfig(task=a.task, algorithm=a.algorithm, seed=a.seed, total_steps=a.steps,
                    reward_delay=a.reward_delay, demos=a.demos, demo_trajectories=a.demo_trajectories,
                    eval_interval=a.eval_interval, eval_episodes=a.eval_episodes, results=a.results,
                    checkpoint_dir=a.checkpoint_dir, checkpoint_interval=a.checkpoint_interval,
                    algo=parse_overrides(a.algorithm, a.task, a.set))
    try:
        trainer = InProcessTrainer(run, progress=True)
    except (ValueError, CheckpointError) as e:
        print(f"dac-train: {e}", file=sys.stderr)
        return 2
    evals = trainer.train()
    for e in evals:
        print(json.dumps({"env_step": e.env_step, "mean_return": round(e.mean_return, 2),
                          "std_return": round(e.std_return, 2)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
