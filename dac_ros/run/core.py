"""The one training core. It consumes transitions, performs K updates per transition after warm-up,
emits versioned policy weights every W updates, and saves/restores everything needed to continue the
same run. The in-process trainer and the learner node drive this same object."""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np
import torch

from dac_ros.algos import ALGORITHMS, Algorithm
from dac_ros.algos.base import Stats
from dac_ros.config import AlgoConfig, config_for
from dac_ros.envs import EnvSpec
from dac_ros.run.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from dac_ros.types import Demonstrations, Transition
from dac_ros.weights import PolicyWeights


@dataclass
class CoreReport:
    """What one consumed transition caused."""

    updates: int = 0
    stats: Stats | None = None
    weights: PolicyWeights | None = None
    past_budget: bool = False
    """The transition came when the run's step budget was consumed (RunSession.consume): not stored, not trained
    on."""


class TrainingCore:
    def __init__(
        self,
        spec: EnvSpec,
        algorithm: str,
        seed: int = 0,
        algo_config: AlgoConfig | None = None,
        weights_interval: int = 1,
        algo: Algorithm | None = None,
    ):
        """`algo`: the algorithm to drive instead of a new one (one seed of an ensemble: dac_ros/run/ensemble.py)."""
        if algorithm not in ALGORITHMS:
            raise ValueError(f"unknown algorithm {algorithm!r}; known: {', '.join(sorted(ALGORITHMS))}")
        self.spec, self.task, self.algorithm_name, self.seed = spec, spec.task, algorithm, seed
        self.cfg = algo_config if algo_config is not None else config_for(algorithm, spec.task)
        if weights_interval < 1:
            raise ValueError(f"weights_interval must be >= 1, got {weights_interval}")
        self.weights_interval = weights_interval
        self.obs_dim, self.act_dim = spec.obs_dim, spec.act_dim
        self.algo: Algorithm = algo if algo is not None else ALGORITHMS[algorithm](spec, self.cfg, seed)
        self.env_steps = 0
        self.update_steps = 0
        self.policy_version = 1  # version 1: the initial weights, before any update
        self.demo_stats: dict[str, float] = {}
        self.demo_size = 0

    @property
    def replay_size(self) -> int:
        """Transitions in the algorithm's replay (0 for an ensemble's, which keeps one per seed)."""
        replay = self.algo.replay
        return len(replay) if replay is not None else 0

    @property
    def needs_demonstrations(self) -> bool:
        return self.algo.uses_demonstrations and self.demo_size == 0

    def set_demonstrations(
        self, demos: Demonstrations, on_epoch: Callable[[int, int, float], None] | None = None
    ) -> dict[str, float]:
        """Give the algorithm D_E; `on_epoch(k, epochs, loss)` follows its fit (DAC's support estimate, Eq. 14),
        also for a seed of an ensemble, whose fit runs in the ensemble's algorithm."""
        fitter = getattr(self.algo, "ensemble", self.algo)
        previous = getattr(fitter, "fit_progress", None)
        fitter.fit_progress = on_epoch
        try:
            self.demo_stats = self.algo.set_demonstrations(demos)
        finally:
            fitter.fit_progress = previous
        self.demo_size = len(demos)
        return self.demo_stats

    def weights(self) -> PolicyWeights:
        layout, data = self.algo.policy_state()
        return PolicyWeights(
            self.policy_version,
            self.algorithm_name,
            self.task,
            self.obs_dim,
            self.act_dim,
            layout,
            data,
            self.update_steps,
        )

    def add_transition(self, t: Transition) -> CoreReport:
        """Consume one (validated) transition: store it, then run the updates it makes due."""
        self.observe(t)
        return self.update(self.algo.updates_due(self.env_steps))

    def observe(self, t: Transition) -> None:
        """Store one (validated) transition without updating (a free-running learner paces its updates)."""
        self.algo.observe(t)
        self.env_steps += 1

    def update(self, n: int) -> CoreReport:
        """Run `n` updates; the report carries the weights when a new policy version was emitted."""
        return self.record_updates(self.algo.update() for _ in range(n))

    def record_updates(self, stats: Iterable[Stats]) -> CoreReport:
        """Count updates already run (their stats, in order): steps, policy versions, and the weights when a
        new version was emitted. `update` runs them; an ensemble runs them for all its seeds at once."""
        report = CoreReport()
        emitted = False
        for s in stats:
            report.stats = s
            self.update_steps += 1
            report.updates += 1
            if self.update_steps % self.weights_interval == 0:
                self.policy_version += 1
                emitted = True
        if emitted:  # materialised once, after the last of this transition's updates
            report.weights = self.weights()
        return report

    # ---- persistence ------------------------------------------------------------------------------
    def state(self) -> tuple[dict[str, torch.Tensor], dict]:
        tensors, algo_meta = self.algo.state_dict()
        meta: dict = {
            "task": self.task,
            "algorithm": self.algorithm_name,
            "seed": self.seed,
            "config": json.loads(json.dumps(dataclasses.asdict(self.cfg))),
            "counters": [self.env_steps, self.update_steps, self.policy_version, self.algo.updates, self.demo_size],
            "demo_stats": self.demo_stats,
            "dims": [self.obs_dim, self.act_dim],
            **algo_meta,
        }
        tensors["rng.torch"] = torch.get_rng_state()
        return tensors, meta

    def load_state(self, tensors: dict[str, torch.Tensor], meta: dict, where: str = "checkpoint") -> None:
        if meta.get("task") != self.task or meta.get("algorithm") != self.algorithm_name:
            raise CheckpointError(
                f"{where}: for {meta.get('algorithm')}/{meta.get('task')}, "
                f"this run is {self.algorithm_name}/{self.task}"
            )
        if meta.get("dims") != [self.obs_dim, self.act_dim]:
            raise CheckpointError(f"{where}: dims {meta.get('dims')} != {[self.obs_dim, self.act_dim]}")
        try:
            self.algo.load_state_dict(tensors, meta)
            (self.env_steps, self.update_steps, self.policy_version, self.algo.updates, self.demo_size) = meta[
                "counters"
            ]
            rng = tensors["rng.torch"]
        except (KeyError, RuntimeError, ValueError) as e:
            raise CheckpointError(f"{where}: does not fit this {self.algorithm_name} network ({e})") from None
        self.demo_stats = meta.get("demo_stats", {})
        torch.set_rng_state(rng)

    def save(self, path: str | os.PathLike, extra_tensors: dict | None = None, extra_state: dict | None = None):
        tensors, meta = self.state()
        tensors.update(extra_tensors or {})
        meta["extra"] = extra_state or {}
        save_checkpoint(path, tensors, meta)

    def load(self, path: str | os.PathLike) -> tuple[dict[str, torch.Tensor], dict]:
        tensors, meta = load_checkpoint(path)
        self.load_state(tensors, meta, str(path))
        return tensors, meta.get("extra", {})


def numpy_rng_state(rng: np.random.Generator) -> str:
    return json.dumps(rng.bit_generator.state)


def set_numpy_rng_state(rng: np.random.Generator, state: str) -> None:
    rng.bit_generator.state = json.loads(state)
