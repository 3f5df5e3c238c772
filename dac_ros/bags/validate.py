"""Checks of demonstration transitions and their grouping into trajectories (what the writer and every reader
apply before D_E is used)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dac_ros.bags.errors import EmptyBagError, MalformedDemoError, NonFiniteDemoError
from dac_ros.types import Transition


@dataclass
class Trajectory:
    """One demonstration trajectory (an episode of one actor) as found in a bag."""

    actor_id: str
    episode_id: int
    length: int
    true_return: float
    """Sum of the undelayed rewards (the paper's return)."""
    delayed_return: float
    end: str
    """'terminated', 'truncated', or why the trajectory is incomplete."""
    indices: list[int] = field(default_factory=list, repr=False)

    @property
    def complete(self) -> bool:
        return self.end in ("terminated", "truncated")


@dataclass
class DemoSummary:
    task: str
    obs_dim: int
    act_dim: int
    trajectories: list[Trajectory]

    @property
    def complete(self) -> list[Trajectory]:
        return [t for t in self.trajectories if t.complete]

    @property
    def returns(self) -> list[float]:
        return [t.true_return for t in self.complete]

    @property
    def mean_return(self) -> float:
        return float(np.mean(self.returns)) if self.returns else float("nan")


def validate_transitions(transitions: list[Transition], where: str) -> DemoSummary:
    """Check demonstrations and group them into trajectories. Raises MalformedDemoError (mixed tasks or
    dims, duplicated (actor, seq)), NonFiniteDemoError (NaN/Inf); incomplete trajectories (not starting at
    step 0, a step gap, no terminal/truncated end) are reported in the summary, not raised."""
    if not transitions:
        raise EmptyBagError(f"{where}: no demonstration transitions")

    def at(i: int) -> str:
        t = transitions[i]
        return f"{where}: transition {i} (seq {t.seq}, actor {t.actor_id!r}, episode {t.episode_id}, step {t.step})"

    first = transitions[0]
    obs_dim, act_dim = np.asarray(first.obs).size, np.asarray(first.action).size
    for i, t in enumerate(transitions):
        if t.task != first.task:
            raise MalformedDemoError(f"{at(i)}: task {t.task!r}, the first transition's is {first.task!r}")
        if np.size(t.obs) != obs_dim or np.size(t.next_obs) != obs_dim or np.size(t.action) != act_dim:
            raise MalformedDemoError(
                f"{at(i)}: obs/action/next_obs sizes {np.size(t.obs)}/{np.size(t.action)}/"
                f"{np.size(t.next_obs)}, expected {obs_dim}/{act_dim}/{obs_dim}"
            )
    for name in ("obs", "action", "next_obs", "reward", "true_reward"):  # vectorised: one pass per field
        if name in ("reward", "true_reward"):
            values = np.fromiter((getattr(t, name) for t in transitions), np.float64, len(transitions))[:, None]
        else:
            values = np.stack([np.asarray(getattr(t, name)).reshape(-1) for t in transitions])
        finite = np.isfinite(values)
        if not finite.all():
            i, j = (int(k[0]) for k in np.nonzero(~finite))
            what = f"{name}[{j}]" if name in ("obs", "action", "next_obs") else name
            raise NonFiniteDemoError(f"{at(i)}: {what} is {values[i, j]} (NaN/Inf in a demonstration)")
    seen: set[tuple[str, int]] = set()
    trajs: dict[tuple[str, int], Trajectory] = {}
    for i, t in enumerate(transitions):
        key = (t.actor_id, t.seq)
        if key in seen:
            raise MalformedDemoError(f"{at(i)}: duplicated sequence number {t.seq} of actor {t.actor_id!r}")
        seen.add(key)
        tr = trajs.get((t.actor_id, t.episode_id))
        if tr is None:
            tr = trajs[(t.actor_id, t.episode_id)] = Trajectory(
                t.actor_id, t.episode_id, 0, 0.0, 0.0, "open" if t.step == 0 else f"starts at step {t.step}"
            )
        elif tr.complete:
            tr.end = f"continues after its last step {tr.length - 1}"
        elif tr.end == "open" and t.step != tr.length:
            tr.end = f"step {tr.length} missing (next is {t.step})"
        tr.indices.append(i)
        tr.length += 1
        tr.true_return += t.true_reward
        tr.delayed_return += t.reward
        if tr.end == "open" and (t.terminated or t.truncated):
            tr.end = "terminated" if t.terminated else "truncated"
    for tr in trajs.values():
        if tr.end == "open":
            tr.end = "no terminal or truncated step (recording stopped mid-episode)"
    return DemoSummary(first.task, obs_dim, act_dim, list(trajs.values()))
