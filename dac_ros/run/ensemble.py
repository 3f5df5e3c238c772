"""Many seeds in one process (`dac-train --seeds 0-4`): E seeds of one (task, algorithm) trained as one
vectorised model (dac_ros/algos/base.py, `seeds`; docs/algorithm.md, "Many seeds in one process").

Each seed is a whole in-process run of its own (dac_ros/run/trainer.py: its SimLoop and environments, its actor
and RNG streams, its RunSession with results CSV and checkpoint, both in the single-seed formats); they share
one algorithm, which each seed's TrainingCore reaches through a `SeedView`. Every environment step, each seed
advances its sim to its next training transition (through any evaluation round due), stores it in its own
replay, then the ensemble runs the K updates due for all seeds at once and each seed's actor receives its
slice of the policy. A seed's checkpoint is that of a single-seed run, so it can be resumed alone."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dac_ros.algos import ALGORITHMS, Algorithm
from dac_ros.algos.base import Stats
from dac_ros.config import RunConfig, config_for
from dac_ros.envs import EnvSpec
from dac_ros.run.checkpoint import CheckpointError
from dac_ros.run.evaluation import EvaluationRecord
from dac_ros.run.hooks import RunHooks
from dac_ros.run.trainer import InProcessTrainer
from dac_ros.types import Demonstrations, Transition


def seed_path(path: str, seed: int, n_seeds: int) -> str:
    """The per-seed path of a results file or checkpoint directory: '{seed}' in it is replaced by the seed;
    without it, several seeds get '_s<seed>' before the suffix (runs/x.csv -> runs/x_s3.csv, runs/ckpt/x ->
    runs/ckpt/x_s3); one seed keeps the path."""
    if not path:
        return path
    if "{seed}" in path:
        return path.replace("{seed}", str(seed))
    if n_seeds == 1:
        return path
    p = Path(path)
    return str(p.with_name(f"{p.stem}_s{seed}{p.suffix}"))


def catch_up(at: Mapping[int, int], train: Callable[[list[int], int], Mapping[int, int]]) -> dict[int, int]:
    """Seeds whose checkpoints stand at different steps (`at`: seed -> step), brought to one step: an ensemble
    resumes from one step, so while the steps differ the seeds furthest behind train together, `train(seeds,
    steps)` (one ensemble of their own, or one seed alone; it returns each seed's step after), to the next step
    of another seed. A seed trained alone for a stretch differs from its run in an ensemble at float32 rounding
    only (docs/algorithm.md, "Many seeds in one process"). Returns every seed's step (all equal); RuntimeError
    naming the seed when one does not reach the step it trained to."""
    at = dict(at)
    while len(set(at.values())) > 1:
        low, step = sorted(set(at.values()))[:2]
        behind = sorted(seed for seed, s in at.items() if s == low)
        reached = train(behind, step - low)
        for seed in behind:
            if reached.get(seed) != step:
                raise RuntimeError(f"seed {seed}: caught up to step {reached.get(seed)}, not {step}")
            at[seed] = step
    return at


class SeedView:
    """Seed e of an ensemble as the algorithm a TrainingCore drives: stores into seed e's replay, sends and
    saves seed e's slice in the single-seed formats. Its updates are run by the ensemble (EnsembleTrainer)."""

    def __init__(self, ensemble: Algorithm, member: int):
        self.ensemble, self.member = ensemble, member
        self.cfg, self.uses_demonstrations = ensemble.cfg, ensemble.uses_demonstrations
        self.replay = ensemble.replays[member]
        self._updates = 0

    @property
    def updates(self) -> int:
        return self._updates

    @updates.setter
    def updates(self, value: int) -> None:  # a restored counter: the ensemble's is every seed's
        self._updates = self.ensemble.updates = int(value)

    def set_demonstrations(self, demos: Demonstrations) -> dict[str, float]:
        if not self.uses_demonstrations:
            return {}
        return self.ensemble.set_demonstrations(demos, member=self.member)  # type: ignore[call-arg]  # (DAC's)

    def observe(self, transition: Transition) -> None:
        self.replay.add_transition(transition)

    def updates_due(self, env_steps: int) -> int:
        return Algorithm.updates_due(self, env_steps)  # type: ignore[arg-type]  # cfg and this seed's replay

    def update(self, batch=None) -> Stats:
        raise RuntimeError("a seed of an ensemble is updated with all its seeds (EnsembleTrainer)")

    def policy_state(self) -> tuple[str, np.ndarray]:
        return self.ensemble.member_policy_state(self.member)

    def state_dict(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        return self.ensemble.member_state_dict(self.member)

    def load_state_dict(self, tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> None:
        self.ensemble.load_member_state_dict(self.member, tensors, meta)


class EnsembleTrainer:
    """E in-process runs of `run` (seeds `seeds`, results and checkpoints per seed: `seed_path`) over one
    ensemble algorithm. `members[e]` is seed e's InProcessTrainer."""

    def __init__(self, run: RunConfig, seeds: list[int], hooks: Iterable[RunHooks] = (), progress: bool = False):
        cls = ALGORITHMS.get(run.algorithm)
        if cls is not None and not cls.supports_ensemble:
            raise ValueError(
                f"--seeds: {run.algorithm} trains one seed per process (several seeds in one model: "
                f"{', '.join(sorted(k for k, c in ALGORITHMS.items() if c.supports_ensemble))})"
            )
        self.run, self.seeds, self.progress = run, list(seeds), progress
        self.algo: Algorithm | None = None
        cfg = config_for(run.algorithm, run.task, run.algo)
        assert cls is not None  # config_for raised for an unknown algorithm

        def view(e: int):
            def make(spec: EnvSpec) -> SeedView:
                if self.algo is None:
                    self.algo = cls(spec, cfg, seeds=self.seeds)
                return SeedView(self.algo, e)

            return make

        n = len(self.seeds)
        self.members = [
            InProcessTrainer(
                dataclasses.replace(
                    run,
                    seed=s,
                    results=seed_path(run.results, s, n),
                    checkpoint_dir=seed_path(run.checkpoint_dir, s, n),
                    train_stats=seed_path(run.train_stats, s, n),
                ),
                hooks=hooks,
                algo=view(e),
            )
            for e, s in enumerate(self.seeds)
        ]
        if self.algo is not None and cfg.compile:  # once for all seeds (SeedView has no warm-up of its own)
            print(f"compiling the {run.algorithm} update of seeds {self.seeds} before the run starts", flush=True)
            self.algo.warm_up()
        steps = {m.core.env_steps for m in self.members}
        if len(steps) > 1:
            raise CheckpointError(
                "the seeds' checkpoints are at different steps "
                f"({', '.join(f's{m.run.seed}: {m.core.env_steps}' for m in self.members)}); "
                "an ensemble resumes from one step"
            )

    @property
    def evaluations(self) -> dict[int, list[EvaluationRecord]]:
        return {m.run.seed: m.evaluations for m in self.members}

    def train(self, steps: int | None = None) -> dict[int, list[EvaluationRecord]]:
        """Run until `steps` more training transitions per seed (or the end of the run), as
        InProcessTrainer.train does for one seed."""
        first = self.members[0]
        target = self.run.total_steps if steps is None else min(self.run.total_steps, first.loop.env_step + steps)
        bar = None
        if self.progress:
            from tqdm import tqdm

            bar = tqdm(
                total=self.run.total_steps,
                initial=first.loop.env_step,
                unit="step",
                dynamic_ncols=True,
                desc=f"{self.run.algorithm} {self.run.task} seeds {self.seeds}",
            )
        while True:
            stored = [self._advance(m, target) for m in self.members]
            if not any(stored):
                break
            if not all(stored):
                raise RuntimeError(
                    "the seeds of an ensemble fell out of step (one stored a transition, another did not)"
                )
            n = first.core.algo.updates_due(first.core.env_steps)
            if any(m.core.algo.updates_due(m.core.env_steps) != n for m in self.members):
                raise RuntimeError("the seeds of an ensemble are due different numbers of updates")
            assert self.algo is not None  # built with the members' cores
            stats = [self.algo.update() for _ in range(n)]
            for e, m in enumerate(self.members):
                m.learned(m.core.record_updates({k: v[e] for k, v in s.items()} for s in stats))
            if bar is not None:
                bar.update(1)
        if bar is not None:
            bar.close()
        for m in self.members:
            if m.run.checkpoint_dir and not m.loop.evaluating:
                m.checkpoint()
        return self.evaluations

    @staticmethod
    def _advance(m: InProcessTrainer, target: int) -> bool:
        """Step seed m's sim (through any evaluation round due) until it stores its next training
        transition (True), or reaches `target` / its end (False)."""
        while m.loop.env_step < target or m.loop.evaluating:
            out = m.step(learn=False)
            if out is None:
                return False
            if out.transition is not None:
                return True
        return False

    def close(self) -> None:
        for m in self.members:
            m.close()
