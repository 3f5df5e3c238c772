"""The learner's side of the delivery protocol (docs/ros.md, "Faults and restarts"): per actor, the seq it
needs next, go-back-N nacks when a seq is not that one, duplicates, gaps, the position it reports to the sims,
and the rules for the end of a run. Pure logic with an injected clock; the learner node publishes the `Ack`s.

Positions: `last_seq` is the last seq accepted per actor (trained on, or queued while demonstrations are set
up), `consumed` the last trained on, `durable` the last in the latest checkpoint. A receiver that starts
without a checkpoint knows no actor: it expects seq 0 from each, and an actor first heard at a later seq is
asked for seq 0 (its sim keeps its log until the learner holds the transitions durably)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

SEQ_WINDOW = 1_000_000
"""Largest plausible jump of an actor's transition seq; a seq further ahead of the one expected is refused (kind
"peer"): accepted, it would make every real transition after it a duplicate."""
AWAIT_TIMEOUT = 10.0
"""Seconds a nacked sim has to re-send the seq asked for; after that a later seq is accepted as a gap (a sim
that keeps no log of its transitions, or no longer holds that seq, cannot re-send it)."""
NACK_PERIOD = 1.0
"""Seconds between repeated nacks while waiting for a sim to re-send."""
AWAIT_NACKS = 5
"""Nacks sent (the first and the repeats) before a wait may run out at AWAIT_TIMEOUT: a learner too busy to
repeat its nack each NACK_PERIOD (a starved timer) has not given the sim the chance the time-out means."""
POSITION_EVERY = 100
"""Free-running: the learner's position goes to a pair's sim every this many of its transitions consumed (and
every tick): it moves the sim's re-send window (sender.REPLAY_WINDOW) and lets it forget what is durable."""
DONE_GRACE = 2.0
"""Free-running: seconds of the updates still allowed once the budget and the final evaluation are in."""
FREE_DONE_GRACE = 6.0
"""Free-running: seconds after the sims' 'done' (or the latest transition) before the learner stops short of
its budget; a done sim re-sends a lost tail after sender.TAIL_STALL (2 s) of its position standing still."""
LOCKSTEP_DONE_GRACE = 10.0
"""Lockstep: seconds after the sims' 'done' before the learner stops without its last messages."""

CONSUME, DROP, REJECT = "consume", "drop", "reject"


@dataclass(frozen=True)
class Ack:
    """A TrainerAck to publish: the ack of `seq` (or, `nack`, the request to re-send from `next_seq`), with the
    position the actor's sim may forget its logged transitions up to (`durable_seq`)."""

    actor_id: str
    seq: int
    next_seq: int
    durable_seq: int
    nack: bool = False


@dataclass(frozen=True)
class Receipt:
    """What to do with one received transition.

    verdict: CONSUME (train on it, or queue it), DROP (uncounted: go-back-N waits for an earlier seq, which the
    sim re-sends in order), REJECT (counted as `kind`: a content problem, "duplicate" or "peer")."""

    verdict: str
    kind: str = ""
    reason: str = ""
    """The rejection's reason, or for an accepted transition after a gap, what is missing."""
    gap: int = 0
    """Seqs skipped before this accepted transition (they never came)."""
    acks: tuple[Ack, ...] = ()
    """To publish now: a nack, or (lockstep) the ack of a duplicate again (its ack was lost or late)."""
    note: str = ""
    """A line for the log: why a nack went out, or why a seq is accepted after a wait."""
    warning: bool = False
    """`note` is a warning (a loss, or what looks like one), not information."""

    @property
    def ok(self) -> bool:
        return self.verdict == CONSUME


@dataclass(frozen=True)
class End:
    """The learner stops: `complete` when the budget (and the final evaluation) is in, else after the sims'
    done and the grace, with `reason` saying what did not arrive."""

    complete: bool
    reason: str = ""


@dataclass
class Wait:
    seq: int
    since: float
    last_nack: float
    nacks: int = 1

    def open(self, now: float) -> bool:
        """Still waiting for the re-send: within AWAIT_TIMEOUT, or fewer than AWAIT_NACKS nacks sent yet."""
        return now - self.since < AWAIT_TIMEOUT or self.nacks < AWAIT_NACKS


@dataclass
class FleetStats:
    """Transitions consumed per actor by this incarnation (count, first seq), those past the step budget, and
    the collection rate: from the first consumed transition to the budget, and from the last actor's join."""

    now: Callable[[], float]
    count: dict[str, int] = field(default_factory=dict)
    first: dict[str, int] = field(default_factory=dict)
    past_budget: int = 0
    collecting: list[float] = field(default_factory=list)
    last_join: tuple[float, int, str] | None = None

    def consumed(self, actor_id: str, seq: int, env_steps: int, total_steps: int) -> None:
        """One transition trained on; `env_steps`: the learner's count after it."""
        now = self.now()
        self.count[actor_id] = self.count.get(actor_id, 0) + 1
        if actor_id not in self.first:
            self.first[actor_id] = seq
            self.last_join = (now, env_steps - 1, actor_id)
        if not self.collecting or env_steps == total_steps:
            self.collecting.append(now)

    def per_actor(self, last: dict[str, int]) -> str:
        """`actor0 1281 (seq 0..1280), actor1 1719 (seq 0..1718)` (`last`: the last seq consumed per actor)."""
        return ", ".join(f"{a} {n} (seq {self.first[a]}..{last[a]})" for a, n in sorted(self.count.items())) or "none"

    def rate(self, env_steps: int) -> str:
        """The collection line, or '' before the budget is reached."""
        if len(self.collecting) != 2 or self.last_join is None:
            return ""
        n, seconds = sum(self.count.values()), self.collecting[1] - self.collecting[0]
        joined, before, actor = self.last_join
        after, window = env_steps - before - 1, self.collecting[1] - joined
        return (
            f"collected {n} transitions in {seconds:.2f} s from the first to the last "
            f"({(n - 1) / max(seconds, 1e-9):.1f} steps/s); {after} in {window:.2f} s after "
            f"the last of {len(self.count)} actor(s) joined ({actor}, after {before})"
        )


class Receiver:
    """The learner's go-back-N receiver for any number of actors (a fleet).

    `lockstep`: the sims wait for each ack (else free-running: positions every tick and every POSITION_EVERY).
    `checkpointing`: the learner checkpoints; without, everything consumed counts as durable (nothing to recover
    from after a restart). `resumed`: the last consumed seq per actor of the checkpoint resumed from (None: no
    checkpoint, every actor starts at seq 0)."""

    def __init__(
        self,
        lockstep: bool,
        now: Callable[[], float],
        checkpointing: bool = True,
        resumed: dict[str, int] | None = None,
    ):
        self.lockstep, self.now, self.checkpointing = lockstep, now, checkpointing
        known = {str(a): int(s) for a, s in (resumed or {}).items()}
        self.last_seq: dict[str, int] = dict(known)
        self.consumed: dict[str, int] = dict(known)
        self.durable: dict[str, int] = dict(known)
        self.contacted: set[str] = set()
        """Actors heard from since this receiver started (a first seq from one of the others is checked against
        the checkpoint's position)."""
        self.awaiting: dict[str, Wait] = {}
        self.missing: dict[str, list[tuple[int, int]]] = {}
        """Per actor, the seq ranges skipped by an accepted transition: lost for good."""
        self.sims_done_at: float | None = None
        self.last_consumed_at = 0.0
        self.finished_at: float | None = None
        self.stats = FleetStats(now)

    # ---- transitions ----------------------------------------------------------------------------------
    def receive(self, actor_id: str, seq: int, problem: tuple[str, str] | None = None) -> Receipt:
        """Judge one transition of `actor_id`; `problem`: (kind, reason) when its content is invalid (wrong task,
        dims, non-finite values), found by the caller. A CONSUME marks the seq accepted."""
        now, a = self.now(), actor_id
        wait = self.awaiting.get(a)
        note = ""
        if wait is not None:
            if seq < wait.seq:
                return Receipt(DROP)  # sent before the sim saw the nack; it re-sends from wait.seq
            if seq > wait.seq and wait.open(now):
                return Receipt(DROP)
            del self.awaiting[a]
            if seq > wait.seq:
                note = (
                    f"{a!r} did not re-send seq {wait.seq} within {now - wait.since:.1f} s and {wait.nacks} nacks "
                    f"(a sim without a log of its transitions?); accepting seq {seq}"
                )
        else:
            last = self.last_seq.get(a)
            if last is None and 0 < seq <= SEQ_WINDOW:
                # no position for this actor (no checkpoint, or one from before it joined): seq 0 comes first
                return self.ask(
                    a,
                    0,
                    f"{a!r} sends seq {seq} first, seq(s) 0..{seq - 1} did not arrive (this learner "
                    f"has no checkpoint of them, or its reader matched late); asking for them",
                )
            if last is not None and not self.lockstep and a in self.contacted and last + 1 < seq <= last + SEQ_WINDOW:
                # free-running, live: the reader's queue overflowed (it keeps 1000); the sim re-sends from its log
                return self.ask(
                    a,
                    last + 1,
                    f"{a!r} sends seq {seq}, seq(s) {last + 1}..{seq - 1} did not arrive "
                    f"(the transition reader overflowed?); asking for them again",
                )
            if last is not None and a not in self.contacted and seq != last + 1 and abs(seq - last) <= SEQ_WINDOW:
                return self.ask(
                    a,
                    last + 1,
                    f"{a!r} sends seq {seq}, this learner needs seq {last + 1} next (it "
                    f"resumed from its checkpoint); asking for it",
                    warning=False,
                )
        return self.judge(a, seq, problem, note)

    def judge(self, a: str, seq: int, problem: tuple[str, str] | None, note: str) -> Receipt:
        last = self.last_seq.get(a)
        if problem is not None:
            return Receipt(REJECT, problem[0], problem[1], note=note, warning=True)
        if last is not None and seq <= last:
            acks = (self.ack(a, seq),) if self.lockstep and seq <= self.consumed.get(a, -1) else ()
            return Receipt(
                REJECT, "duplicate", f"seq already seen (last accepted {last})", acks=acks, note=note, warning=True
            )
        first = last + 1 if last is not None else 0
        if seq - first >= SEQ_WINDOW:
            what = f"the last accepted {last}" if last is not None else "seq 0, the first expected"
            return Receipt(
                REJECT,
                "peer",
                f"seq {seq - (last if last is not None else 0)} ahead of {what} (at most {SEQ_WINDOW})",
                note=note,
                warning=True,
            )
        gap = seq - first
        reason = ""
        if gap > 0:
            self.missing.setdefault(a, []).append((first, seq - 1))
            reason = f"{gap} seq(s) missing ({first}..{seq - 1})"
        self.last_seq[a] = seq
        self.contacted.add(a)
        return Receipt(CONSUME, reason=reason, gap=gap, note=note, warning=True)

    def ask(self, actor_id: str, seq: int, note: str, warning: bool = True) -> Receipt:
        """Wait for `actor_id`'s sim to re-send from `seq` (a nack now, repeated by tick()); drop what showed it."""
        now = self.now()
        self.awaiting[actor_id] = Wait(seq, now, now)
        self.contacted.add(actor_id)
        return Receipt(DROP, acks=(self.ack(actor_id, seq - 1, nack=True),), note=note, warning=warning)

    def consumed_one(self, actor_id: str, seq: int, env_steps: int, total_steps: int) -> bool:
        """`seq` of `actor_id` was trained on (`env_steps`: the learner's count after it). True when its ack is
        due now (lockstep: every one; free-running: every POSITION_EVERY of the actor's); the caller checkpoints
        first when one is due, so the ack then tells the sim it may forget the transition."""
        self.consumed[actor_id] = seq
        self.last_consumed_at = self.now()
        self.stats.consumed(actor_id, seq, env_steps, total_steps)
        return self.lockstep or self.stats.count[actor_id] % POSITION_EVERY == 0

    def past_budget(self) -> int:
        """A transition came after the step budget was consumed (not trained on); the count so far."""
        self.stats.past_budget += 1
        return self.stats.past_budget

    # ---- acks -----------------------------------------------------------------------------------------
    def ack(self, actor_id: str, seq: int, nack: bool = False) -> Ack:
        durable = self.durable.get(actor_id, -1) if self.checkpointing else self.consumed.get(actor_id, -1)
        wait = self.awaiting.get(actor_id)
        next_seq = wait.seq if wait is not None else self.last_seq.get(actor_id, -1) + 1
        return Ack(actor_id, seq, next_seq, durable, nack)

    def tick(self, done: bool = False) -> list[Ack]:
        """Every half second: nacks again where a sim has not re-sent within NACK_PERIOD (the nack was lost, or
        the sim started after it); free-running, each actor's position (not once the learner is done)."""
        now, out = self.now(), []
        for a, wait in self.awaiting.items():
            if now - wait.last_nack >= NACK_PERIOD:
                wait.last_nack, wait.nacks = now, wait.nacks + 1
                out.append(self.ack(a, self.last_seq.get(a, 0), nack=True))
        if not self.lockstep and not done:
            out += [self.ack(a, seq) for a, seq in self.consumed.items() if a not in self.awaiting]
        return out

    # ---- checkpoints ----------------------------------------------------------------------------------
    def checkpointed(self) -> dict:
        """The learner saved a checkpoint at its consumed position: that is durable now. Returns the state to
        save with it (transitions accepted but queued are not in it: the sims re-send them)."""
        self.durable = dict(self.consumed)
        return {"last_seq": dict(self.consumed), "consumed": dict(self.consumed)}

    # ---- the run's end --------------------------------------------------------------------------------
    def sims_done(self) -> None:
        """A sim said it is done with the whole budget taken: the grace of end() starts (once)."""
        if self.sims_done_at is None:
            self.sims_done_at = self.now()

    def end(self, finished: bool, updates_left: bool = False, tick: bool = False) -> End | None:
        """Whether the learner stops now. `finished`: the budget is consumed and the final evaluation recorded;
        free-running, the updates still allowed (`updates_left`) run for at most DONE_GRACE first. `tick`: the
        periodic call, which also stops a learner short of its finish LOCKSTEP_DONE_GRACE / FREE_DONE_GRACE s
        after the sims' done or the latest transition, whichever is later, and not while it waits for a re-send
        (a restarted learner sees a done sim's latched Status, then gets its log) that may still come: a wait
        no longer open (AWAIT_TIMEOUT and AWAIT_NACKS passed), with nothing from that sim since, holds nothing up."""
        now = self.now()
        if finished:
            if not self.lockstep:
                if self.finished_at is None:
                    self.finished_at = now
                if updates_left and now - self.finished_at < DONE_GRACE:
                    return None
            return End(True)
        grace = LOCKSTEP_DONE_GRACE if self.lockstep else FREE_DONE_GRACE
        waiting = any(w.open(now) for w in self.awaiting.values())
        if (
            tick
            and self.sims_done_at is not None
            and not waiting
            and now - max(self.sims_done_at, self.last_consumed_at) > grace
        ):
            return End(False, f"the sim is done but nothing more came for {grace:g} s")
        return None

    def losses(self) -> str:
        """'' when nothing was lost, else e.g. `3 transition(s) never arrived (actor0 seq 5..7)`."""
        n = sum(hi - lo + 1 for ranges in self.missing.values() for lo, hi in ranges)
        if not n:
            return ""
        where = ", ".join(f"{a} seq {lo}..{hi}" for a, ranges in sorted(self.missing.items()) for lo, hi in ranges[:5])
        return f"{n} transition(s) never arrived ({where})"
