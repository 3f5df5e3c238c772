"""The learner's statistics in the recording: one update's stats (keys of `Algorithm.update()`) averaged
over windows of `every` updates, with the throughput, the replay size, the policy version and the
support indicator (Eq. 15) on replay and demonstration states."""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np
import rerun as rr

from dac_ros.viz.stream import Stream, is_tensor, to_floats

# learner statistics (keys of Algorithm.update()) -> entity path under /learner
STAT_PATHS: dict[str, str] = {
    "loss/discriminator": "learner/loss/discriminator",
    "loss/policy": "learner/loss/policy",
    "loss/v": "learner/loss/v",
    "loss/q": "learner/loss/q",
    "kl_reward": "learner/reward/augmented",
    "support/replay": "learner/support/replay",
    "support/demo": "learner/support/demo",
    "discriminator/accuracy": "learner/discriminator/accuracy",
    "log_ratio": "learner/discriminator/log_ratio",
    "q_mean": "learner/value/q_mean",
    "alpha": "learner/policy/entropy_coef",
    "entropy": "learner/policy/entropy",
}


def stat_path(key: str) -> str:
    """The entity of statistic `key`: STAT_PATHS, else /learner/<key> (each part escaped)."""
    return STAT_PATHS.get(key, "learner/" + "/".join(rr.escape_entity_path_part(p) for p in key.split("/")))


class Window:
    """Running sums of named scalars (python floats or tensors), averaged on flush."""

    def __init__(self):
        self.values: dict[str, list[Any]] = {}
        self.n = 0

    def add(self, stats: Mapping[str, Any]) -> None:
        for k, v in stats.items():
            self.values.setdefault(k, []).append(v)
        self.n += 1

    def means(self) -> dict[str, float]:
        """Means over the window (one device sync), and reset."""
        keys = list(self.values)
        lists = [self.values[k] for k in keys]
        self.values, self.n = {}, 0
        if lists and len({len(v) for v in lists}) == 1 and all(is_tensor(v) for vals in lists for v in vals):
            import torch

            try:  # the common case: every key every update, 0-d tensors on one device -> one stack, one sync
                stacked = torch.stack([v for vals in lists for v in vals]).detach().float()
                return dict(zip(keys, stacked.view(len(lists), -1).mean(1).cpu().tolist()))
            except (RuntimeError, TypeError):
                pass
        flat: list[Any] = []
        for vals in lists:
            if all(is_tensor(v) for v in vals):
                import torch

                flat.append(torch.stack([v.detach().reshape(()).float() for v in vals]).mean())
            else:
                flat.append(float(np.mean(to_floats(vals))))
        return dict(zip(keys, to_floats(flat)))


class LearnerStats:
    """Windows of `every` updates. `add` returns whether the window is full; `flush` logs it."""

    def __init__(self, every: int):
        self.every = int(every)
        self.window = Window()
        self.demo_support: float | None = None  # repeated with every window (a reference line)
        self._last: tuple[int, int, int, int] | None = None  # update_step, env_step, replay_size, policy_version
        self._rate: float | None = None  # updates/s as the caller measured it, if it did
        self._rate_t0 = time.perf_counter()
        self._rate_u0: int | None = None

    def add(
        self,
        update_step: int,
        env_step: int,
        stats: Mapping[str, Any],
        replay_size: int,
        policy_version: int,
        updates_per_s: float | None,
    ) -> bool:
        if self._rate_u0 is None:  # updates/s is measured from the first update on
            self._rate_u0, self._rate_t0 = int(update_step), time.perf_counter()
        self.window.add(stats)
        self._last = (int(update_step), int(env_step), int(replay_size), int(policy_version))
        self._rate = updates_per_s
        return self.window.n >= self.every

    def flush(self, stream: Stream) -> None:
        """Log the window's means at its last update_step/env_step (a partial window too)."""
        if self.window.n == 0 or self._last is None:
            return
        update_step, env_step, replay_size, policy_version = self._last
        means = self.window.means()
        now = time.perf_counter()
        rate = self._rate
        if rate is None and self._rate_u0 is not None and now > self._rate_t0:
            rate = (update_step - self._rate_u0) / (now - self._rate_t0)
        self._rate_t0, self._rate_u0 = now, update_step
        stream.set_times(env_step=env_step, update_step=update_step)
        for key, value in means.items():
            stream.scalar(stat_path(key), value)
            if not math.isfinite(value):
                stream.warn_once(f"nonfinite:{key}", f"{key} is {value} at update {update_step}")
        if self.demo_support is not None:
            stream.scalar("learner/support/demo", self.demo_support)
        if rate is not None:
            stream.scalar("learner/throughput/updates_per_s", rate)
        stream.scalar("learner/replay/size", replay_size)
        stream.scalar("learner/policy/version", policy_version)

    def support(
        self, stream: Stream, update_step: int, replay_support: Any, demo_support: Any, env_step: int | None
    ) -> None:
        """The support indicator (Eq. 15) on replay and/or demonstration states (either may be None)."""
        stream.set_times(env_step=env_step, update_step=update_step)
        if replay_support is not None:
            stream.scalar("learner/support/replay", to_floats([replay_support])[0])
        if demo_support is not None:
            self.demo_support = to_floats([demo_support])[0]
            stream.scalar("learner/support/demo", self.demo_support)
