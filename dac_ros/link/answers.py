"""The actor's side of the step protocol (docs/ros.md, "Faults and restarts"): every Observation is answered once.
A re-sent one (same seq: its Action was lost or late) gets the cached Action again, with no new random draw; in
lockstep (and a free-running sim's final evaluation) an Observation that asks for a newer policy than the one held
waits for it. Pure logic, generic in the
messages (the actor node keeps the Observation and the Action it published)."""

from __future__ import annotations

from collections import OrderedDict
from typing import Generic, TypeVar

ANSWER_CACHE = 64
"""Answered Observations remembered for idempotent re-answers."""

O = TypeVar("O")  # an Observation
A = TypeVar("A")  # its Action


class Answers(Generic[O, A]):
    """Answers by seq and the one Observation held for a policy version."""

    def __init__(self, size: int = ANSWER_CACHE):
        self.size = size
        self.answers: OrderedDict[int, A] = OrderedDict()
        self.waiting: O | None = None
        """The Observation that needs a newer policy than the one held."""
        self.waiting_seq = -1
        self.waiting_version = 0

    def again(self, seq: int) -> A | None:
        """The Action already published for `seq` (publish it again), or None."""
        return self.answers.get(seq)

    def is_waiting(self, seq: int) -> bool:
        """`seq` is the Observation held for its policy (a re-send of it: nothing to do)."""
        return self.waiting is not None and self.waiting_seq == seq

    def hold(self, obs: O, seq: int, min_policy_version: int, version: int) -> bool:
        """Keep `obs` until the policy it asks for arrives (True), instead of answering it now: lockstep, every
        step's; free-running, the final evaluation's (its sim asks for the learner's last version; 0 otherwise)."""
        if min_policy_version <= version:
            return False
        self.waiting, self.waiting_seq, self.waiting_version = obs, seq, min_policy_version
        return True

    def release(self, version: int) -> O | None:
        """A policy `version` arrived: the held Observation to answer now, or None."""
        if self.waiting is None or version < self.waiting_version:
            return None
        obs, self.waiting = self.waiting, None
        return obs

    def answered(self, seq: int, reply: A) -> None:
        """`reply` was published for `seq` (the oldest answers beyond `size` are forgotten); nothing is held now."""
        self.waiting = None
        self.answers[seq] = reply
        while len(self.answers) > self.size:
            self.answers.popitem(last=False)


def run_over(from_self: bool, state: str, env_step: int, total_steps: int, learner_done: bool) -> bool:
    """A Status that ends an actor's run: another node's `done` with every step taken (a single pair's sim), or
    the learner's `done` (a fleet: the learner ends the run, its sims end with it)."""
    return not from_self and state == "done" and (env_step >= total_steps or learner_done)
