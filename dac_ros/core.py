"""The one training core. It consumes transitions, performs K updates per transition after warm-up,
emits versioned policy weights every W updates, and saves/restores everything needed to continue the
same run. The in-process trainer and the learner node drive this same object."""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass

import numpy as np
import torch

from dac_ros.algos import ALGORITHMS, Algorithm
from dac_ros.algos.base import Stats
from dac_ros.checkpoint import (
    CheckpointError,
    load_checkpoint,
    optimizer_from_flat,
    optimizer_to_flat,
    save_checkpoint,
)
from dac_ros.config import AlgoConfig, config_for
from dac_ros.types import Demonstrations, Transition
from dac_ros.weights import PolicyWeights


@dataclass
class CoreReport:
    """What one consumed transition caused."""

    updates: int = 0
    stats: Stats | None = None
    weights: PolicyWeights | None = None


class TrainingCore:
    def __init__(self, task: str, algorithm: str, obs_dim: int, act_dim: int, action_low, action_high,
                 seed: int = 0, algo_config: AlgoConfig | None = None, weights_interval: int = 1):
        if algorithm not in ALGORITHMS:
            raise ValueError(f"unknown algorithm {algorithm!r}; known: {', '.join(sorted(ALGORITHMS))}")
        self.task, self.algorithm_name, self.seed = task, algorithm, seed
        self.cfg = algo_config if algo_config is not None else config_for(algorithm, task)
        if weights_interval < 1:
            raise ValueError(f"weights_interval must be >= 1, got {weights_interval}")
        self.weights_interval = weights_interval
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.algo: Algorithm = ALGORITHMS[algorithm](obs_dim, act_dim, action_low, action_high, self.cfg, seed)
        self.env_steps = 0
        self.update_steps = 0
        self.policy_version = 1  # version 1: the initial weights, before any update
        self.demo_stats: dict[str, float] = {}
        self.demo_size = 0

    @property
    def needs_demonstrations(self) -> bool:
        return self.algo.uses_demonstrations and self.demo_size == 0

    def set_demonstrations(self, demos: Demonstrations) -> dict[str, float]:
        self.demo_stats = self.algo.set_demonstrations(demos)
        self.demo_size = len(demos)
        return self.demo_stats

    def weights(self) -> PolicyWeights:
        layout, data = self.algo.policy_state()
        return PolicyWeights(self.policy_version, self.algorithm_name, self.task, self.obs_dim, self.act_dim,
                             layout, data, self.update_steps)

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
        report = CoreReport()
        emitted = False
        for _ in range(n):
            report.stats = self.algo.update()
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
        tensors: dict[str, torch.Tensor] = {}
        meta: dict = {"task": self.task, "algorithm": self.algorithm_name, "seed": self.seed,
                      "config": json.loads(json.dumps(dataclasses.asdict(self.cfg))),
                      "counters": [self.env_steps, self.update_steps, self.policy_version, self.algo.updates,
                                   self.demo_size],
                      "demo_stats": self.demo_stats, "dims": [self.obs_dim, self.act_dim], "optimizers": {}}
        for name, m in self.algo.modules().items():
            for k, v in m.state_dict().items():
                tensors[f"module.{name}.{k}"] = v.detach().cpu().contiguous()
        for name, opt in self.algo.optimizers().items():
            t, m = optimizer_to_flat(f"optim.{name}", opt)
            tensors.update(t)
            meta["optimizers"][name] = m
        for name, v in self.algo.extra_tensors().items():
            tensors[f"extra.{name}"] = v.detach().cpu().reshape(-1).clone()
        tensors.update(self.algo.replay.state_dict())
        if getattr(self.algo, "demos", None) is not None:
            for f, v in self.algo.demos._asdict().items():
                tensors[f"demos.{f}"] = v.cpu().contiguous()
        tensors["rng.algo"] = self.algo.generator.get_state()
        tensors["rng.torch"] = torch.get_rng_state()
        extra_state = getattr(self.algo, "extra_state", None)
        if extra_state is not None:
            meta["algo_state"] = extra_state()
        return tensors, meta

    def load_state(self, tensors: dict[str, torch.Tensor], meta: dict, where: str = "checkpoint") -> None:
        if meta.get("task") != self.task or meta.get("algorithm") != self.algorithm_name:
            raise CheckpointError(f"{where}: for {meta.get('algorithm')}/{meta.get('task')}, "
                                  f"this run is {self.algorithm_name}/{self.task}")
        if meta.get("dims") != [self.obs_dim, self.act_dim]:
            raise CheckpointError(f"{where}: dims {meta.get('dims')} != {[self.obs_dim, self.act_dim]}")
        try:
            for name, m in self.algo.modules().items():
                head = f"module.{name}."
                m.load_state_dict({k[len(head):]: v for k, v in tensors.items() if k.startswith(head)})
            for name, opt in self.algo.optimizers().items():
                optimizer_from_flat(f"optim.{name}", opt, tensors, meta["optimizers"][name])
            for name, v in self.algo.extra_tensors().items():
                if f"extra.{name}" not in tensors and name in self.algo.optional_extra:
                    continue  # state added after the checkpoint was written: keep its initial value
                with torch.no_grad():
                    v.copy_(tensors[f"extra.{name}"].reshape(v.shape))
            self.algo.replay.load_state_dict(tensors)
        except (KeyError, RuntimeError, ValueError) as e:
            raise CheckpointError(f"{where}: does not fit this {self.algorithm_name} network ({e})") from None
        if "demos.obs" in tensors:
            from dac_ros.types import Batch

            self.algo.demos = Batch(*(tensors[f"demos.{f}"].to(self.algo.device) for f in Batch._fields))
        (self.env_steps, self.update_steps, self.policy_version, self.algo.updates,
         self.demo_size) = meta["counters"]
        self.demo_stats = meta.get("demo_stats", {})
        self.algo.generator.set_state(tensors["rng.algo"])
        torch.set_rng_state(tensors["rng.torch"])
        if "algo_state" in meta and hasattr(self.algo, "load_extra_state"):
            self.algo.load_extra_state(meta["algo_state"])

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
