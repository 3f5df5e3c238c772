"""The sim's side of the delivery protocol (docs/ros.md, "Faults and restarts"): every published transition
and evaluation stays in a log, by seq and by env step, until the learner says it holds it durably; a learner
that lacks some (a nack, a restart, a lost tail) gets them again, in order, from the log. Pure logic with an
injected clock, generic in what it logs (the sim node keeps the messages it published); the node publishes
what the decisions name and steps on when they say so."""

from __future__ import annotations

from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Generic, TypeVar

REPLAY_BURST = 100
"""Free-running: logged transitions re-sent per 10 ms tick after a learner's nack."""
REPLAY_WINDOW = 200
"""Free-running re-send window: at most this many seqs past the learner's acknowledged position in flight, so
the re-sends of a fleet's sims together stay within the learner's reader (it keeps 1000) instead of pushing
out the very seq it asked for (which made it ask again: a re-send storm)."""
TAIL_STALL = 2.0
"""Free-running, done: seconds the learner's position may stay below this sim's last seq (its acks still coming),
counted from the later of its last move and this sim's done, before the sim re-sends the tail. Lost last
transitions leave no later seq that would show the learner a gap."""
LOG_LIMIT = 50_000
"""Free-running: the sim pauses when this many transitions wait for the learner's checkpoint (a learner
that is down); lockstep never gets near it (the learner checkpoints every checkpoint_interval)."""

P = TypeVar("P")  # a logged transition (what the node publishes)
E = TypeVar("E")  # a logged evaluation


@dataclass
class AckOutcome(Generic[P, E]):
    """What an ack (or nack, or free-running position) from the learner asks of the sim."""

    ignored: bool = False
    """From an older incarnation of the learner (still in flight): nothing to do."""
    restarted: bool = False
    """From a newer incarnation than the one heard so far (a learner restarted)."""
    evaluations: list[E] = field(default_factory=list)
    """To publish again: a new learner records each evaluation once."""
    note: str = ""
    """A line for the log (a re-send starts)."""
    warning: bool = False
    resend: P | None = None
    """Lockstep: publish this logged transition and wait for its ack."""
    step_on: bool = False
    """Lockstep: the pending transition is acked; take the next step."""


class Sender(Generic[P, E]):
    """The sim's log and re-sends. `head`: the next seq the sim will produce (restored from its checkpoint)."""

    def __init__(self, lockstep: bool, now: Callable[[], float], head: int = 0):
        self.lockstep, self.now, self.head = lockstep, now, head
        self.log: OrderedDict[int, P] = OrderedDict()
        self.eval_log: dict[int, E] = {}
        self.incarnation = 0
        """Of the learner whose acks are taken (0: none heard yet)."""
        self.learner_next: int | None = None
        """The seq that learner needs next from this sim."""
        self.learner_next_since = 0.0
        self.learner_done = False
        self.done_at = 0.0
        self.replaying = False
        """Re-sending logged transitions the learner lacks; the sim takes no new step meanwhile."""
        self.replay: deque[int] = deque()
        """Free-running: seqs still to re-send."""
        self.pending: P | None = None
        """Lockstep: the transition waiting for its ack."""
        self.pending_since = 0.0
        self.hold_until = 0.0
        """Lockstep: no ack time-out before this (the learner is collecting its demonstrations)."""

    # ---- what the sim produces ------------------------------------------------------------------------
    @property
    def paused(self) -> bool:
        """No new step now: re-sending, or (free-running) the log is full (a learner that is down)."""
        return self.replaying or (not self.lockstep and len(self.log) >= LOG_LIMIT)

    def add(self, seq: int, payload: P) -> bool:
        """A new transition: logged. True: publish it now (lockstep: then wait for its ack). False: not now, as
        the learner already has it (a restarted sim behind the learner, lockstep: no wait either), or it is
        queued behind a re-send (free-running)."""
        self.log[seq] = payload
        self.head = max(self.head, seq + 1)
        if self.lockstep and self.learner_next is not None and seq < self.learner_next:
            return False
        self.pending, self.pending_since = payload, self.now()
        if not self.lockstep:
            self.pending = None
            if self.replaying:
                self.replay.append(seq)
                return False
        return not self.replaying

    def add_evaluation(self, step: int, payload: E) -> None:
        self.eval_log[step] = payload

    @property
    def waiting(self) -> bool:
        """Lockstep: a published transition waits for its ack."""
        return self.pending is not None

    # ---- the learner's acks ---------------------------------------------------------------------------
    def on_ack(
        self,
        incarnation: int,
        next_seq: int,
        durable_seq: int,
        durable_eval_step: int,
        nack: bool,
        done: bool,
        stepping: bool,
    ) -> AckOutcome[P, E]:
        """An ack (lockstep), a free-running learner's position, or a nack (re-send from `next_seq`). `done`: this
        sim took its last step; `stepping`: it will publish new transitions (not done, finishing or paused), whose
        seqs show a restarted learner what it lacks, so such a sim re-sends only when asked."""
        out: AckOutcome[P, E] = AckOutcome()
        if incarnation < self.incarnation:
            out.ignored = True
            return out
        now = self.now()
        new = incarnation != self.incarnation
        before = self.learner_next
        if new:
            out.restarted = self.incarnation != 0
            self.incarnation, self.learner_next = incarnation, next_seq
            out.evaluations = list(self.eval_log.values())
        elif nack or self.learner_next is None:
            self.learner_next = next_seq
        else:
            self.learner_next = max(self.learner_next, next_seq)
        if self.learner_next != before:
            self.learner_next_since = now
        self.trim(durable_seq, durable_eval_step)
        learner_next = self.learner_next
        behind = learner_next < self.head
        stalled = (
            not self.lockstep
            and done
            and not nack
            and not new
            and not self.replaying
            and now - max(self.learner_next_since, self.done_at) > TAIL_STALL
        )
        # a nack; free-running also a new learner's first position when this sim sends nothing it could nack, or
        # re-sends for the learner before it (that re-send starts at the old learner's seq, above what this one
        # needs, and its bursts never go REPLAY_WINDOW past this one's position: it would never send again)
        if (
            behind
            and not self.learner_done
            and (nack or (new and not self.lockstep and (self.replaying or not stepping)))
        ):
            out.note = (
                f"the learner asks for seq {learner_next} on; re-sending {self.head - learner_next} "
                f"transition(s) from the log"
            )
            self.replay_from(learner_next)
        elif behind and not self.learner_done and stalled:
            # this sim is done and the learner's position has stayed below its last seq: the tail was lost
            out.note = (
                f"the learner's position stays at seq {learner_next} {TAIL_STALL:g} s after this sim's done, "
                f"which sent up to seq {self.head - 1}; re-sending {self.head - learner_next} "
                f"transition(s) from the log"
            )
            out.warning = True
            self.replay_from(learner_next)
            self.learner_next_since = now  # the next try only after another stall
        if not self.lockstep:
            return out
        if done:  # the learner may still need what the log holds: one by one, each ack asking for the next
            if behind:
                out.resend = self.resend(learner_next)
            else:
                self.replaying, self.pending = False, None
            return out
        if behind:
            if self.replaying or nack:
                out.resend = self.resend(learner_next)
            return out
        self.replaying = False
        if self.pending is not None:
            self.pending = None
            out.step_on = True
        return out

    def trim(self, durable_seq: int, durable_eval_step: int) -> None:
        """Forget what the learner's checkpoint holds."""
        while self.log and next(iter(self.log)) <= durable_seq:  # in seq order
            self.log.popitem(last=False)
        for step in [s for s in self.eval_log if s <= durable_eval_step]:
            del self.eval_log[step]

    def learner_status(self, incarnation: int, learner_done: bool, done: bool) -> P | None:
        """A learner's Status (only those at or above the incarnation heard). A done learner asks for nothing
        more: a re-send in progress stops. Lockstep, a restarted learner while this sim is done: nothing it sends
        would make the learner ask for what it lacks, so the oldest logged transition goes (returned: publish it
        and wait for its ack; an ack or a nack answers it)."""
        if learner_done:
            self.learner_done = True
            self.replaying = False
            self.replay.clear()
            return None
        if (
            self.lockstep
            and done
            and self.incarnation
            and incarnation > self.incarnation
            and self.log
            and self.pending is None
        ):
            return self.resend(next(iter(self.log)))
        return None

    # ---- re-sends -------------------------------------------------------------------------------------
    def start(self) -> tuple[list[E], P | None]:
        """The peers are matched: the evaluations a learner may not have (a restored log), and, with a restored
        log of transitions, lockstep: the oldest to publish (the learner's answer says where it is);
        free-running: a re-send of the whole log begins (burst())."""
        evaluations = list(self.eval_log.values())
        if not self.log:
            return evaluations, None
        if self.lockstep:
            return evaluations, self.resend(next(iter(self.log)))
        self.replaying, self.replay = True, deque(self.log)
        return evaluations, None

    def replay_from(self, seq: int) -> None:
        """Re-send the logged transitions from `seq` on, in order, taking no new step meanwhile."""
        self.replaying = True
        self.replay = deque(s for s in self.log if s >= seq)

    def resend(self, seq: int) -> P | None:
        """Lockstep: logged transition `seq` (or the oldest logged after it, when the log no longer holds it) to
        publish, now pending its ack; None when the log holds nothing from `seq` on."""
        payload = self.log.get(seq)
        if payload is None:
            later = next((s for s in self.log if s >= seq), None)
            if later is None:
                return None
            payload = self.log[later]
        self.pending, self.pending_since = payload, self.now()
        return payload

    def oldest_from(self, seq: int) -> int | None:
        """The first logged seq at or after `seq` (None: none)."""
        return next((s for s in self.log if s >= seq), None)

    def burst(self) -> list[P]:
        """Free-running, every 10 ms while re-sending: the next logged transitions, at most REPLAY_BURST and
        never REPLAY_WINDOW past the learner's position (or, when the log no longer holds that, its oldest)."""
        if self.lockstep or not self.replaying:
            return []
        base = self.learner_next if self.learner_next is not None else (self.replay[0] if self.replay else 0)
        if self.log and base not in self.log:
            base = max(base, next(iter(self.log)))  # what the log still holds: a learner asking for less waits it out
        out: list[P] = []
        while self.replay and len(out) < REPLAY_BURST and self.replay[0] < base + REPLAY_WINDOW:
            seq = self.replay.popleft()
            if seq >= base and seq in self.log:  # below base: the learner has it
                out.append(self.log[seq])
        if not self.replay:
            self.replaying = False
        return out

    def timed_out(self, ack_timeout: float) -> P | None:
        """Lockstep: the pending transition had no ack within `ack_timeout` (not counting a hold): the one to send
        again (the first the learner lacks, when it is behind)."""
        now = self.now()
        if now < self.hold_until:
            self.pending_since = now  # the full time-out starts when the learner is ready
            return None
        if self.pending is None or now - self.pending_since <= ack_timeout:
            return None
        if self.learner_next is not None and self.learner_next < self.head:
            return self.resend(self.learner_next)
        self.pending_since = now
        return self.pending

    # ---- the end --------------------------------------------------------------------------------------
    def finished(self) -> None:
        """This sim took its last step."""
        self.done_at = self.now()

    @property
    def holding(self) -> bool:
        """The log still holds what the learner has not made durable (a done sim waits, unless the learner is
        done)."""
        return not self.learner_done and bool(self.replaying or self.log or self.eval_log)
