"""In-process trainer: the sim loop, the actor and the training core of a run in one process, with no
DDS. Benchmarks, quick experiments and expert training use it; the learner node drives the same
TrainingCore over DDS, and in lockstep mode both produce the same transitions and evaluation returns.

Usage:
    dac-train --task Hopper-v5 --algorithm dac --demos bags/hopper --steps 100000 --seed 0 \
        --results runs/hopper_dac.csv --checkpoint-dir runs/ckpt/hopper_dac_s0
A run killed midway resumes from its checkpoint when started again with the same arguments.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable

from dac_ros.algos import Algorithm
from dac_ros.config import RunConfig, config_for, task_spec
from dac_ros.envs import EnvSpec
from dac_ros.run.actor import PolicyActor
from dac_ros.run.checkpoint import CheckpointError
from dac_ros.run.core import CoreReport, TrainingCore, numpy_rng_state, set_numpy_rng_state
from dac_ros.run.evaluation import EpisodeRecord, EvaluationRecord
from dac_ros.run.hooks import RunHooks
from dac_ros.run.session import RunSession
from dac_ros.run.simloop import SimLoop, StepResult


class InProcessTrainer:
    """The sim loop and the actor of a run, driving its RunSession by direct calls."""

    def __init__(
        self,
        run: RunConfig,
        hooks: Iterable[RunHooks] = (),
        progress: bool = False,
        algo: Callable[[EnvSpec], Algorithm] | None = None,
    ):
        """`algo`: makes the algorithm for the task's spec instead of the session (one seed of an ensemble,
        dac_ros/run/ensemble.py)."""
        self.run = run
        task_spec(run.task)
        warmup = config_for(run.algorithm, run.task, run.algo).warmup_steps
        self.loop = SimLoop(
            run.task,
            run.seed,
            run.reward_delay,
            run.total_steps,
            warmup,
            run.eval_interval,
            run.eval_episodes,
            algorithm=run.algorithm,
        )
        self.session = RunSession(
            run,
            self.loop.spec,
            checkpoint_path=run.checkpoint_dir or None,
            hooks=hooks,
            algo=algo(self.loop.spec) if algo is not None else None,
        )
        self.actor = PolicyActor(self.loop.spec, seed=run.seed)
        self.actor.load_weights(self.core.weights())
        self.episodes: list[EpisodeRecord] = []
        self.progress = progress
        self._stop = False
        # A resumed run keeps the demonstration set (and DAC's fitted support estimate) of its checkpoint,
        # as the learner node does: restoring first skips re-fitting the RND predictor only to overwrite it.
        if self.session.has_checkpoint:
            self.restore()
        self.session.warm_up()
        if not self.session.load_demonstrations():
            raise ValueError(f"{run.algorithm} needs demonstrations: set demos to a bag or .npz")
        self.session.start()

    @property
    def core(self) -> TrainingCore:
        return self.session.core

    @property
    def algo_cfg(self):
        return self.session.algo_cfg

    @property
    def evaluations(self) -> list[EvaluationRecord]:
        return self.session.evaluations

    # ---- one step of the sim-actor-learner cycle ------------------------------------------------
    def step(self, learn: bool = True) -> StepResult | None:
        """Advance by one request; None when the run is finished. `learn=False`: a transition is stored only
        (an ensemble runs the updates for all its seeds, then calls `learned`)."""
        req = self.loop.request()
        if req is None:
            return None
        action = self.actor.act(req.obs, deterministic=req.evaluation, warmup=req.warmup)
        out = self.loop.feed(action, 0 if req.warmup else self.actor.version)
        for h in self.session.hooks:
            h.on_sim_step(self.loop, req, out)
        if out.transition is not None:
            if not learn:
                self.session.consume(out.transition, lockstep=False)
            else:
                report = self.session.consume(out.transition)
                if report.weights is not None:
                    self.actor.load_weights(report.weights)
        if out.episode is not None:
            self.episodes.append(out.episode)
            self.session.record_episode(out.episode)
        if out.evaluation is not None:
            self.session.record_evaluation(out.evaluation)
        if learn and out.transition is not None:
            self.after_transition()
        return out

    def after_transition(self) -> None:
        """What follows a training transition's updates: a checkpoint when one is due."""
        if not self.loop.evaluating and self.session.checkpoint_due():
            self.checkpoint()

    def learned(self, report: CoreReport) -> None:
        """The updates an ensemble ran after this seed's transition (`step(learn=False)`)."""
        self.session.report(report)
        if report.weights is not None:
            self.actor.load_weights(report.weights)
        self.after_transition()

    def train(self, steps: int | None = None) -> list[EvaluationRecord]:
        """Run until `steps` more training transitions (or the end of the run)."""
        target = self.run.total_steps if steps is None else min(self.run.total_steps, self.loop.env_step + steps)
        self._stop = False  # a stop requested during an earlier call ended that call only
        bar = None
        if self.progress:
            from tqdm import tqdm

            bar = tqdm(
                total=self.run.total_steps,
                initial=self.loop.env_step,
                unit="step",
                dynamic_ncols=True,
                desc=f"{self.run.algorithm} {self.run.task} s{self.run.seed}",
            )
        shown, t_shown = self.loop.env_step, time.monotonic()
        while self.loop.env_step < target or self.loop.evaluating:
            if self._stop and not self.loop.evaluating:
                break
            if self.step() is None:
                break
            if bar is not None and self.loop.env_step - shown >= 200 and time.monotonic() - t_shown >= 1.0:
                bar.update(self.loop.env_step - shown)
                shown, t_shown = self.loop.env_step, time.monotonic()
                p = self.session.progress()
                bar.set_postfix(eval=f"{p['last_eval_return']:.1f}", upd_s=f"{p['updates_per_s']:.0f}")
        if bar is not None:
            bar.update(self.loop.env_step - shown)
            bar.close()
        if self.run.checkpoint_dir and not self.loop.evaluating:
            self.checkpoint()
        return self.evaluations

    def request_stop(self) -> None:
        """End the running `train` call at the next step boundary outside an evaluation (the run stays
        resumable; a later `train` call continues)."""
        self._stop = True

    def close(self) -> None:
        """Let the hooks flush (Rerun, progress); the trainer is not used after this."""
        self.session.close()

    # ---- checkpoint / resume -------------------------------------------------------------------
    def checkpoint(self, path: str | None = None) -> None:
        extra_tensors = {"rng.actor_torch": self.actor.generator.get_state()}
        extra_state = {"sim": self.loop.state_dict(), "actor_rng": numpy_rng_state(self.actor.rng)}
        self.session.checkpoint(extra_tensors, extra_state, path=path)

    def restore(self) -> None:
        resumed = self.session.resume()
        assert resumed is not None, "restore() runs only where the session has a checkpoint"
        tensors, extra = resumed
        try:
            self.loop.load_state_dict(extra["sim"])
            set_numpy_rng_state(self.actor.rng, extra["actor_rng"])
            self.actor.generator.set_state(tensors["rng.actor_torch"])
        except KeyError as e:
            raise CheckpointError(f"{self.session.checkpoint_path}: missing trainer state {e}") from None
        self.actor.version = 0
        self.actor.load_weights(self.core.weights())
