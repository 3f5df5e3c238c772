"""What the nodes check on every message they receive (no rclpy here, so it is tested without DDS):
counters that Status reports, transition validation with per-actor sequence tracking, and the collection
of a streamed demonstration set until it is complete."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from dac_ros.link.receiver import SEQ_WINDOW  # the learner's transitions: its Receiver judges their seqs
from dac_ros.types import Demonstrations, Transition

KINDS = ("shape", "nonfinite", "task", "duplicate", "peer", "other")
"""Why a message (or a parameter change) is rejected; each has its Status counter (other: `rejected` only)."""


@dataclass
class Counters:
    """The counters of dac_msgs/Status; `rejected` counts every rejection, the others one kind each."""

    received: int = 0
    accepted: int = 0
    rejected: int = 0
    rejected_shape: int = 0
    rejected_nonfinite: int = 0
    rejected_task: int = 0
    duplicates: int = 0
    gaps: int = 0
    last_seq: int = 0
    last_error: str = ""
    rejected_peer: int = 0

    def reject(self, kind: str, reason: str) -> str:
        """Count one rejection of `kind` (see KINDS); returns `reason`."""
        if kind not in KINDS:
            raise ValueError(f"unknown rejection kind {kind!r}")
        self.rejected += 1
        attr = {
            "shape": "rejected_shape",
            "nonfinite": "rejected_nonfinite",
            "task": "rejected_task",
            "duplicate": "duplicates",
            "peer": "rejected_peer",
        }.get(kind)
        if attr:
            setattr(self, attr, getattr(self, attr) + 1)
        self.last_error = reason
        return reason


class Verdict(NamedTuple):
    ok: bool
    kind: str = ""
    """Rejection kind when not ok."""
    reason: str = ""
    """What was wrong and where (also set for an accepted message after a gap)."""
    gap: int = 0
    """Sequence numbers skipped before this accepted message."""


def nonfinite(name: str, values: np.ndarray) -> str:
    """'' when every value is finite, else e.g. 'obs[3]=nan'."""
    values = np.asarray(values)
    if np.isfinite(values).all():
        return ""
    i = int(np.flatnonzero(~np.isfinite(values.reshape(-1)))[0])
    return f"{name}[{i}]={values.reshape(-1)[i]}"


def check_vector(name: str, values: np.ndarray, dim: int) -> tuple[str, str] | None:
    """(kind, reason) when `values` is not `dim` finite floats, else None."""
    values = np.asarray(values)
    if values.shape != (dim,):
        return "shape", f"{name} has {values.size} values, expected {dim}"
    bad = nonfinite(name, values)
    return ("nonfinite", f"non-finite {bad}") if bad else None


class TransitionChecker:
    """Validates transitions (task, dims, finite values) and tracks each actor's sequence numbers:
    a seq at or below the last accepted one is a duplicate (rejected), a jump is a gap (counted, accepted),
    a jump beyond SEQ_WINDOW is refused (a forged or broken peer)."""

    def __init__(
        self, task: str, obs_dim: int, act_dim: int, what: str = "transition", counters: Counters | None = None
    ):
        self.task, self.obs_dim, self.act_dim, self.what = task, obs_dim, act_dim, what
        self.counters = counters if counters is not None else Counters()
        self.last_seq: dict[str, int] = {}

    def where(self, t: Transition) -> str:
        return f"{self.what} seq {t.seq} from {t.actor_id!r} (episode {t.episode_id}, step {t.step})"

    def validate(self, t: Transition) -> tuple[str, str] | None:
        """(kind, reason) when the content of `t` is invalid (task, dims, finite values), else None; its seq
        is not judged (the learner's transitions: dac_ros.link.Receiver)."""
        problem = None
        if t.task != self.task:
            problem = "task", f"task {t.task!r}, this learner trains {self.task!r}"
        else:
            for name, values, dim in (
                ("obs", t.obs, self.obs_dim),
                ("action", t.action, self.act_dim),
                ("next_obs", t.next_obs, self.obs_dim),
            ):
                problem = check_vector(name, values, dim)
                if problem:
                    break
            if problem is None and not (np.isfinite(t.reward) and np.isfinite(t.true_reward)):
                problem = "nonfinite", f"non-finite reward {t.reward} / true_reward {t.true_reward}"
        return problem

    def check(self, t: Transition) -> Verdict:
        """Validate `t` and, when valid, record its seq as accepted."""
        c = self.counters
        c.received += 1
        where = self.where(t)
        problem = self.validate(t)
        if problem is None:
            last = self.last_seq.get(t.actor_id)
            if last is not None and t.seq <= last:
                problem = "duplicate", f"seq already seen (last accepted {last})"
            elif last is not None and t.seq - last > SEQ_WINDOW:
                problem = "peer", f"seq {t.seq - last} ahead of the last accepted {last} (at most {SEQ_WINDOW})"
        if problem is not None:
            kind, reason = problem
            return Verdict(False, kind, c.reject(kind, f"{where}: {reason}"))
        last = self.last_seq.get(t.actor_id)
        gap = t.seq - (last + 1 if last is not None else 0)
        reason = ""
        if gap > 0:
            c.gaps += gap
            first = last + 1 if last is not None else 0
            reason = f"{where}: {gap} seq(s) missing ({first}..{t.seq - 1})"
        self.last_seq[t.actor_id] = t.seq
        c.accepted += 1
        c.last_seq = t.seq
        return Verdict(True, reason=reason, gap=gap)


@dataclass
class DemoCollector:
    """Collects a streamed demonstration set D_E until it is complete: `count` transitions accepted, or an
    end marker's count reached, or (`idle_timeout` > 0) no new transition for that long (after an end
    marker whose count was not reached, that many seconds after the marker, the shortfall counted as gaps)."""

    checker: TransitionChecker
    count: int = 0
    idle_timeout: float = 5.0
    transitions: list[Transition] = field(default_factory=list)
    expected: int | None = None
    marker_time: float | None = None
    last_time: float | None = None
    done_reason: str = ""

    def add(self, t: Transition, now: float) -> Verdict:
        verdict = self.checker.check(t)
        if verdict.ok:
            self.transitions.append(t)
            self.last_time = now
        return verdict

    def marker(self, expected: int, now: float) -> None:
        """The publisher says it sent `expected` demonstration transitions (ignored when 0)."""
        if expected > 0:
            self.expected, self.marker_time = int(expected), now

    def complete(self, now: float) -> bool:
        """True once the set is complete (done_reason says why)."""
        if self.done_reason:
            return True
        n = len(self.transitions)
        if self.count > 0:
            if n >= self.count:
                self.done_reason = f"demo_count {self.count} reached"
            return bool(self.done_reason)
        idle = self.idle_timeout > 0 and (self.last_time is None or now - self.last_time >= self.idle_timeout)
        if self.expected is not None:
            if n >= self.expected:
                self.done_reason = f"end marker: {self.expected} sent, all received"
            elif idle and self.marker_time is not None and now - self.marker_time >= self.idle_timeout and n > 0:
                self.checker.counters.gaps += self.expected - n
                self.done_reason = (
                    f"end marker: {self.expected} sent, {self.expected - n} missing after {self.idle_timeout} s"
                )
        elif idle and n > 0:
            self.done_reason = f"nothing new for {self.idle_timeout} s"
        return bool(self.done_reason)

    def demonstrations(self, trajectories: int = 0) -> Demonstrations:
        """D_E from the collected transitions, episodes renumbered 0.. by (actor, episode) in arrival order."""
        ids: dict[tuple[str, int], int] = {}
        renumbered = []
        for t in self.transitions:
            k = ids.setdefault((t.actor_id, t.episode_id), len(ids))
            renumbered.append(t if k == t.episode_id else Transition(**{**t.__dict__, "episode_id": k}))
        return Demonstrations.from_transitions(renumbered).first_trajectories(trajectories)


def check_policy_arch(layout: str, hidden: tuple[int, ...]) -> str:
    """'' when a PolicyWeights layout describes a policy with these hidden layers, else what differs."""
    try:
        arch = json.loads(layout)["arch"]
        got = list(arch["hidden"])
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        return f"layout names no policy architecture ({e!r})"
    return "" if got == list(hidden) else f"hidden layers {got}, this actor's policy has {list(hidden)}"


def check_action(action: np.ndarray, act_dim: int) -> tuple[str, str] | None:
    """(kind, reason) when an action is not `act_dim` finite floats."""
    return check_vector("action", action, act_dim)
