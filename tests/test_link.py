"""The delivery protocol (dac_ros.link) without DDS: a Sender per sim, one Receiver, a wire the test controls
(reordering, loss, duplicates), an injected clock. Each test drives the objects as the nodes do: the learner
node publishes the receiver's acks, the sim node publishes what the sender's decisions name."""

from __future__ import annotations

import sys

import pytest
from fakes import FakeClock

from dac_ros.link import (
    AWAIT_NACKS,
    AWAIT_TIMEOUT,
    FREE_DONE_GRACE,
    LOCKSTEP_DONE_GRACE,
    NACK_PERIOD,
    POSITION_EVERY,
    REPLAY_WINDOW,
    SEQ_WINDOW,
    TAIL_STALL,
    Ack,
    Receiver,
    Sender,
)


class Learner:
    """A learner node's use of a Receiver: trains on what it accepts, checkpoints every `interval`, acks."""

    def __init__(
        self,
        clock: FakeClock,
        lockstep: bool,
        resumed: dict[str, int] | None = None,
        incarnation: int = 1,
        interval: int = 10**9,
        total: int = 10**9,
    ):
        self.r = Receiver(lockstep, clock, checkpointing=True, resumed=resumed)
        self.incarnation, self.interval, self.total = incarnation, interval, total
        self.trained: list[tuple[str, int]] = []
        self.out: list[Ack] = []  # acks to the sims, in order
        self.rejected: list[str] = []
        self.since_checkpoint = 0

    def deliver(self, actor: str, seq: int) -> None:
        receipt = self.r.receive(actor, seq)
        self.out += receipt.acks
        if not receipt.ok:
            if receipt.verdict == "reject":
                self.rejected.append(receipt.kind)
            return
        self.trained.append((actor, seq))
        due = self.r.consumed_one(actor, seq, len(self.trained), self.total)
        self.since_checkpoint += 1
        if self.since_checkpoint >= self.interval:
            self.r.checkpointed()
            self.since_checkpoint = 0
        if due:
            self.out.append(self.r.ack(actor, seq))

    def seqs(self, actor: str = "actor0") -> list[int]:
        return [s for a, s in self.trained if a == actor]

    def wait(self, clock: FakeClock, seconds: float, period: float = 0.5) -> None:
        """`seconds` pass with the learner's tick every `period` s (its repeated nacks go out)."""
        for _ in range(round(seconds / period)):
            clock.advance(period)
            self.out += self.r.tick()


class Sim:
    """A sim node's use of a Sender; `wire`: what it published, in order (the test delivers it)."""

    def __init__(self, clock: FakeClock, lockstep: bool, actor: str = "actor0", head: int = 0):
        self.s: Sender[int, int] = Sender(lockstep, clock, head)
        self.actor, self.wire, self.done, self.notes = actor, [], False, []

    def step(self) -> bool:
        """One training step if the sender lets it (lockstep: not while waiting for an ack)."""
        if self.s.paused or self.s.waiting or self.done:
            return False
        seq = self.s.head
        if self.s.add(seq, seq):
            self.wire.append(seq)
        return True

    def ack(self, a: Ack, incarnation: int) -> None:
        if a.actor_id != self.actor:
            return
        out = self.s.on_ack(
            incarnation, a.next_seq, a.durable_seq, -1, a.nack, self.done, stepping=not self.done and not self.s.paused
        )
        if out.note:
            self.notes.append(out.note)
        if out.resend is not None:
            self.wire.append(out.resend)

    def tick(self) -> None:
        self.wire += self.s.burst()


def pump(
    learner: Learner,
    sims: list[Sim],
    steps: int,
    drop=lambda actor, seq: False,
    rounds: int = 100_000,
    clock: FakeClock | None = None,
    until: int | None = None,
) -> None:
    """Lockstep or free-running to `steps` transitions trained: each round every sim steps once (up to seq
    `until`, default `steps`), the wire is delivered (except what `drop` loses), acks go back, the 10 ms tick
    runs (and the learner's every 50th)."""
    for k in range(rounds):
        if len(learner.trained) >= steps:
            return
        for sim in sims:
            if sim.s.head < (until if until is not None else steps):
                sim.step()
        for sim in sims:
            wire, sim.wire = sim.wire, []
            for seq in wire:
                if not drop(sim.actor, seq):
                    learner.deliver(sim.actor, seq)
        acks, learner.out = learner.out, []
        for a in acks:
            for sim in sims:
                sim.ack(a, learner.incarnation)
        if clock is not None:
            clock.advance(0.01)
            if k % 50 == 0:
                learner.out += learner.r.tick()
        for sim in sims:
            sim.tick()
    pytest.fail(f"not done after {rounds} rounds: {len(learner.trained)} trained")


# ---- one sim, one learner ------------------------------------------------------------------------------
@pytest.mark.parametrize("lockstep", [True, False])
def test_in_order_delivery_trains_every_seq_once_and_the_log_drains_to_the_checkpoint(lockstep):
    clock = FakeClock()
    learner, sim = Learner(clock, lockstep, interval=50), Sim(clock, lockstep)
    pump(learner, [sim], 510, clock=clock)
    assert learner.seqs() == list(range(510)) and learner.rejected == [] and learner.r.losses() == ""
    learner.out += learner.r.tick()  # the free-running position (lockstep: every ack carried it)
    for a in learner.out:
        sim.ack(a, 1)
    assert min(sim.s.log) == 500  # what the learner's latest checkpoint (at 500 transitions) holds is forgotten
    assert learner.r.end(finished=True) is not None and learner.r.end(finished=True).complete


def test_free_running_loss_is_nacked_and_re_sent_from_the_log():
    clock = FakeClock()
    learner, sim = Learner(clock, lockstep=False), Sim(clock, lockstep=False)
    lost = {40, 41, 42, 300}
    pump(learner, [sim], 600, drop=lambda a, s: s in lost and not lost.discard(s), clock=clock)
    assert learner.seqs() == list(range(600)) and learner.r.losses() == ""
    assert "duplicate" not in learner.rejected  # the re-send starts at the seq asked for
    assert any("asks for seq 40 on" in n for n in sim.notes) and any("asks for seq 300 on" in n for n in sim.notes)


def test_reordering_delivers_each_seq_once_in_order():
    clock = FakeClock()
    learner, sim = Learner(clock, lockstep=False), Sim(clock, lockstep=False)
    for _ in range(8):
        sim.step()
    for seq in (0, 2, 1, 3, 5, 4, 6, 7):  # swapped pairs on the wire
        learner.deliver("actor0", seq)
    sim.wire = []
    for _ in range(20):  # the nacks' re-sends
        for a in learner.out:
            sim.ack(a, 1)
        learner.out = []
        sim.tick()
        for seq in sim.wire:
            learner.deliver("actor0", seq)
        sim.wire = []
        clock.advance(NACK_PERIOD)
        learner.out += learner.r.tick()
    assert learner.seqs() == list(range(8)) and learner.r.losses() == ""
    assert set(learner.rejected) <= {"duplicate"}  # copies of what came early are refused, never trained twice


@pytest.mark.parametrize("lockstep", [True, False])
def test_duplicates_are_refused_and_lockstep_re_acks_them(lockstep):
    clock = FakeClock()
    learner = Learner(clock, lockstep)
    for seq in (0, 1, 1, 2, 0):
        learner.deliver("actor0", seq)
    assert learner.seqs() == [0, 1, 2] and learner.rejected == ["duplicate", "duplicate"]
    if lockstep:  # each consumed seq acked, and each duplicate acked again with the seq needed next
        assert [(a.seq, a.next_seq) for a in learner.out] == [(0, 1), (1, 2), (1, 2), (2, 3), (0, 3)]
    else:  # free-running: positions only every POSITION_EVERY (and on the tick)
        assert learner.out == []


def test_lockstep_lost_ack_times_out_and_the_re_sent_transition_is_re_acked():
    clock = FakeClock()
    learner, sim = Learner(clock, lockstep=True), Sim(clock, lockstep=True)
    sim.step()
    learner.deliver("actor0", sim.wire.pop())
    learner.out.clear()  # the ack is lost
    assert sim.s.timed_out(1.0) is None and not sim.step()  # waiting, within the time-out
    clock.advance(1.5)
    again = sim.s.timed_out(1.0)
    assert again == 0
    learner.deliver("actor0", again)
    assert learner.rejected == ["duplicate"] and learner.out[-1].next_seq == 1
    sim.ack(learner.out.pop(), 1)
    assert sim.step() and sim.wire == [1]


def test_hold_defers_the_lockstep_ack_timeout():
    clock = FakeClock()
    sim = Sim(clock, lockstep=True)
    sim.step()
    sim.s.hold_until = clock() + 10
    clock.advance(5)
    assert sim.s.timed_out(1.0) is None  # the learner is setting its demonstrations up
    sim.s.hold_until = 0.0
    clock.advance(0.5)
    assert sim.s.timed_out(1.0) is None  # the full time-out starts at the end of the hold
    clock.advance(1.0)
    assert sim.s.timed_out(1.0) == 0


# ---- restarts ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("lockstep", [True, False])
def test_learner_restarted_without_a_checkpoint_asks_for_seq_0_and_gets_everything(lockstep):
    """The case of issue 34: a learner killed before its first checkpoint and started again. It used to take
    the next seq as a gap (`seq 2121 ... 2121 seq(s) missing (0..2120)`) and train on 2879 of 5000 steps; now
    it asks for seq 0 and the sim re-sends its whole log (the learner never made any of it durable)."""
    clock = FakeClock()
    total, killed_at = 5000, 2121
    first, sim = Learner(clock, lockstep, interval=10_000, total=total), Sim(clock, lockstep)
    for step in (1000, 2000):
        sim.s.add_evaluation(step, step)
    pump(first, [sim], killed_at, clock=clock)
    sim.step()  # seq 2121 published; the learner is killed before it arrives
    sim.wire.clear()
    assert len(sim.s.log) == killed_at + 1  # nothing durable: the sim keeps it all
    second = Learner(clock, lockstep, resumed=None, incarnation=2, total=total)  # no checkpoint
    if lockstep:  # the sim waits for the ack the first learner never sent: its time-out re-sends
        clock.advance(6.0)
        second.deliver("actor0", sim.s.timed_out(5.0))
    else:
        sim.step()
        second.deliver("actor0", sim.wire.pop())
    assert second.trained == [] and second.out[-1].nack and second.out[-1].next_seq == 0
    out = sim.s.on_ack(2, 0, -1, -1, True, False, stepping=True)
    assert out.restarted and out.evaluations == [1000, 2000]  # re-published; the results writer keeps one each
    if out.resend is not None:
        sim.wire.append(out.resend)
    pump(second, [sim], total, clock=clock)
    assert second.seqs() == list(range(total)) and second.r.losses() == ""
    assert second.r.end(finished=True).complete


def test_learner_restarted_from_a_checkpoint_asks_for_the_seq_after_it():
    clock = FakeClock()
    first, sim = Learner(clock, lockstep=True, interval=300), Sim(clock, lockstep=True)
    pump(first, [sim], 1150, clock=clock)
    sim.step()  # seq 1150, lost with the learner
    sim.wire.clear()
    assert min(sim.s.log) == 900  # durable to 899 (the checkpoint at 900 transitions)
    second = Learner(clock, lockstep=True, resumed={"actor0": 899}, incarnation=2)
    clock.advance(6.0)
    second.deliver("actor0", sim.s.timed_out(5.0))  # seq 1150, re-sent for want of its ack
    assert second.out[-1].nack and second.out[-1].next_seq == 900
    pump(second, [sim], 2000 - 900, clock=clock, until=2000)
    assert second.seqs() == list(range(900, 2000)) and second.r.losses() == ""


def test_free_running_learner_restarted_from_a_checkpoint_gets_the_rest():
    clock = FakeClock()
    first, sim = Learner(clock, lockstep=False, interval=500), Sim(clock, lockstep=False)
    pump(first, [sim], 1200, clock=clock)
    first.out += first.r.tick()
    for a in first.out:
        sim.ack(a, 1)
    second = Learner(clock, lockstep=False, resumed={"actor0": 999}, incarnation=2)
    pump(second, [sim], 3000 - 1000, clock=clock, until=3000)
    assert second.seqs() == list(range(1000, 3000)) and second.r.losses() == ""
    assert second.rejected.count("duplicate") == 0


def test_free_running_learner_restarted_while_its_sim_re_sends_gets_the_re_send_from_its_own_position():
    """Seen in CI: the learner nacked seq 1022, the sim began re-sending from it (taking no new step), the learner
    was killed and its successor resumed from its checkpoint at 800. The sim kept its re-send queue from 1022,
    whose burst never goes 200 past the new learner's 800: nothing more went out, and the run hung. A new
    learner's first position restarts a re-send in progress from the seq that learner needs."""
    clock = FakeClock()
    first, sim = Learner(clock, lockstep=False, interval=800), Sim(clock, lockstep=False)
    pump(first, [sim], 1000, clock=clock)
    for _ in range(300):  # on to seq 1299; seqs 1022.. lost on the way
        sim.step()
    sim.wire.clear()
    out = sim.s.on_ack(1, 1022, 799, -1, True, False, stepping=True)  # the first learner's nack
    assert sim.s.replaying and out.note
    sim.tick()  # the first burst (the first learner is killed before it arrives)
    sim.wire.clear()
    second = Learner(clock, lockstep=False, resumed={"actor0": 799}, incarnation=2)
    second.out += second.r.tick()  # its first position: seq 800 next
    for a in second.out:
        sim.ack(a, 2)
    second.out.clear()
    pump(second, [sim], 1300 - 800, clock=clock, until=1300)
    assert second.seqs() == list(range(800, 1300)) and second.r.losses() == ""


@pytest.mark.parametrize("checkpoint", [True, False])
def test_sim_restarted_behind_the_learner_steps_on_without_re_publishing(checkpoint):
    """Lockstep. With its checkpoint the sim resumes behind the learner and re-sends its oldest logged
    transition; without, it starts again at seq 0. Either way the learner re-acks the duplicate with the seq
    it needs next, and the sim publishes nothing below it."""
    clock = FakeClock()
    learner, sim = Learner(clock, lockstep=True, interval=300), Sim(clock, lockstep=True)
    pump(learner, [sim], 1150, clock=clock)
    restored = Sim(clock, lockstep=True, head=900 if checkpoint else 0)
    if checkpoint:
        for seq in range(900, 1000):  # its log as its checkpoint (at 1000) held it
            restored.s.log[seq] = seq
        restored.s.head = 1000
        _, first = restored.s.start()
        restored.wire.append(first)
    pump(learner, [restored], 2000, clock=clock)
    assert learner.seqs() == list(range(2000)) and learner.rejected == ["duplicate"]
    assert learner.r.losses() == ""


def test_a_sim_without_the_seq_asked_for_re_sends_what_it_holds_and_the_rest_is_a_counted_loss():
    """Free-running: the learner asks for seq 0 of a sim whose log starts at 500 (its learner had no checkpoint
    directory, so all it consumed counted as durable): the sim re-sends from 500 and does not stall; after
    AWAIT_TIMEOUT the learner accepts 500 and reports 0..499 as lost."""
    clock = FakeClock()
    sim = Sim(clock, lockstep=False, head=500)
    for seq in range(500, 700):
        sim.s.log[seq] = seq
    sim.s.head = 700
    learner = Learner(clock, lockstep=False, incarnation=2)
    learner.deliver("actor0", 700)
    assert learner.out[-1].next_seq == 0
    sim.ack(learner.out.pop(), 2)
    sim.tick()
    assert sim.wire[:2] == [500, 501]  # not stuck below the window of a seq it no longer holds
    for seq in sim.wire:
        learner.deliver("actor0", seq)
    assert learner.trained == []  # within AWAIT_TIMEOUT: dropped, waiting for seq 0
    learner.wait(clock, AWAIT_TIMEOUT + 0.5)
    learner.deliver("actor0", 500)
    assert learner.seqs() == [500] and learner.r.losses() == "500 transition(s) never arrived (actor0 seq 0..499)"


def test_a_wait_for_a_re_send_does_not_run_out_on_a_learner_whose_tick_was_starved():
    """The learner's tick (its repeated nacks) did not run for longer than AWAIT_TIMEOUT (a busy executor): the
    sim has had one nack, so a later seq is still dropped, not accepted as a gap; once AWAIT_NACKS nacks went out
    over AWAIT_TIMEOUT the wait may end. The re-send that comes meanwhile closes it with nothing lost."""
    clock = FakeClock()
    learner = Learner(clock, lockstep=False)
    for seq in range(3):
        learner.deliver("actor0", seq)
    learner.deliver("actor0", 5)  # 3, 4 lost: a nack
    assert learner.out[-1].nack and learner.out[-1].next_seq == 3
    clock.advance(AWAIT_TIMEOUT + 5.0)  # no tick meanwhile
    learner.deliver("actor0", 9)
    assert learner.seqs() == [0, 1, 2] and learner.r.losses() == ""
    assert "actor0" in learner.r.awaiting
    learner.wait(clock, (AWAIT_NACKS - 1) * NACK_PERIOD)  # the tick again: the repeats go out
    assert sum(a.nack for a in learner.out) == AWAIT_NACKS
    for seq in range(3, 10):  # the re-send
        learner.deliver("actor0", seq)
    assert learner.seqs() == list(range(10)) and learner.r.losses() == ""


def test_a_wait_runs_out_after_the_time_out_and_the_nacks():
    clock = FakeClock()
    learner = Learner(clock, lockstep=False)
    learner.deliver("actor0", 0)
    learner.deliver("actor0", 4)
    learner.wait(clock, AWAIT_TIMEOUT - 0.5)  # nacks enough, time not yet
    learner.deliver("actor0", 6)
    assert learner.seqs() == [0]
    learner.wait(clock, 1.0)
    learner.deliver("actor0", 7)
    assert learner.seqs() == [0, 7] and learner.r.losses() == "6 transition(s) never arrived (actor0 seq 1..6)"


# ---- a fleet ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("lockstep", [True, False])
def test_a_fleet_keeps_seqs_nacks_and_positions_per_actor(lockstep):
    clock = FakeClock()
    learner = Learner(clock, lockstep, interval=100, total=1500)
    sims = [Sim(clock, lockstep, f"actor{i}") for i in range(3)]
    lost = {("actor1", 7), ("actor2", 123)} if not lockstep else set()
    pump(learner, sims, 1500, drop=lambda a, s: (a, s) in lost and not lost.discard((a, s)), clock=clock)
    for i in range(3):
        seqs = learner.seqs(f"actor{i}")
        assert seqs == list(range(len(seqs))) and len(seqs) >= 400, (i, seqs[:10])
    assert learner.r.losses() == "" and "duplicate" not in learner.rejected
    assert learner.r.stats.per_actor(learner.r.consumed) == ", ".join(
        f"actor{i} {len(learner.seqs(f'actor{i}'))} (seq 0..{len(learner.seqs(f'actor{i}')) - 1})" for i in range(3)
    )
    assert all(a.actor_id in {"actor0", "actor1", "actor2"} for a in learner.r.tick())


def test_an_actor_first_heard_past_seq_0_is_asked_for_it_and_one_far_ahead_is_refused():
    clock = FakeClock()
    learner = Learner(clock, lockstep=True)
    learner.deliver("actor3", 2)
    assert learner.out[-1] == Ack("actor3", -1, 0, -1, nack=True)
    learner.deliver("actor4", SEQ_WINDOW + 5)
    assert learner.rejected == ["peer"] and learner.trained == []
    learner.deliver("actor3", 0)
    assert learner.seqs("actor3") == [0]


# ---- the end of a run ---------------------------------------------------------------------------------------
def test_a_nack_after_the_sim_is_done_re_sends_until_the_learner_is_done():
    clock = FakeClock()
    sim = Sim(clock, lockstep=False)
    for _ in range(300):
        sim.step()
    sim.done = True
    sim.s.finished()
    sim.wire = []
    assert sim.s.holding
    sim.ack(Ack("actor0", 0, 0, -1, nack=True), 7)
    for _ in range(3):
        sim.tick()
    assert sim.wire == list(range(REPLAY_WINDOW)) and sim.s.replaying  # the window, then the rest as it moves
    assert sim.s.learner_status(7, learner_done=True, done=True) is None
    assert not sim.s.replaying and not sim.s.holding  # a done learner asks for nothing more: the sim may exit
    sim.wire = []
    sim.tick()
    assert sim.wire == []


def test_a_lockstep_nack_after_done_re_sends_one_per_ack():
    clock = FakeClock()
    learner, sim = Learner(clock, lockstep=True), Sim(clock, lockstep=True)
    pump(learner, [sim], 50, clock=clock)
    sim.done = True
    sim.s.finished()
    second = Learner(clock, lockstep=True, incarnation=2)  # restarted, no checkpoint
    assert sim.s.learner_status(2, learner_done=False, done=True) == 0  # the oldest logged goes unasked
    sim.wire.append(0)
    pump(second, [sim], 50, clock=clock)
    assert second.seqs() == list(range(50))


def test_a_done_sim_re_sends_a_lost_tail_once_the_position_stands_still():
    clock = FakeClock()
    learner, sim = Learner(clock, lockstep=False), Sim(clock, lockstep=False)
    pump(learner, [sim], 197, clock=clock)
    for _ in range(3):
        sim.step()  # 197..199, lost
    sim.wire, sim.done = [], True
    sim.s.finished()
    position = learner.r.tick()[-1]
    sim.ack(position, 1)
    assert not sim.s.replaying  # not yet: the position may still move
    clock.advance(TAIL_STALL + 0.1)
    sim.ack(position, 1)
    sim.tick()
    assert sim.wire == [197, 198, 199] and "stays at seq 197" in sim.notes[-1]


def test_free_running_first_position_does_not_re_send_what_is_in_flight():
    """The spurious `rejected (duplicate #1)` of every free-running run: the learner's first position (a new
    incarnation to the sim) came while transitions were on the wire, and the sim re-sent them. A sim that
    steps on re-sends only when asked: its next seqs would show a restarted learner what it lacks."""
    clock = FakeClock()
    learner, sim = Learner(clock, lockstep=False), Sim(clock, lockstep=False)
    for _ in range(50):
        sim.step()
    for seq in sim.wire[:30]:
        learner.deliver("actor0", seq)
    sim.ack(learner.r.tick()[-1], 1)  # the first position: next seq 30, while 30..49 are in flight
    assert not sim.s.replaying and sim.notes == []
    for seq in sim.wire[30:]:
        learner.deliver("actor0", seq)
    sim.wire = []
    pump(learner, [sim], 2 * POSITION_EVERY + 50, clock=clock)
    assert learner.rejected == [] and learner.seqs() == list(range(2 * POSITION_EVERY + 50))
    done = Sim(clock, lockstep=False)  # a sim that sends nothing more does re-send on a new learner's position
    for _ in range(10):
        done.step()
    done.done = True
    done.ack(Ack("actor0", 4, 5, -1), 9)
    done.tick()
    assert done.wire[-5:] == [5, 6, 7, 8, 9]


@pytest.mark.parametrize("lockstep", [True, False])
def test_run_end_grace_after_the_sims_done(lockstep):
    clock = FakeClock()
    learner = Learner(clock, lockstep)
    grace = LOCKSTEP_DONE_GRACE if lockstep else FREE_DONE_GRACE
    learner.deliver("actor0", 0)
    learner.r.sims_done()
    clock.advance(grace - 0.5)
    assert learner.r.end(finished=False, tick=True) is None
    learner.deliver("actor0", 5 if not lockstep else 1)  # free-running: a gap, nacked: the wait holds the end
    clock.advance(1.0)
    if not lockstep:
        assert learner.r.end(finished=False, tick=True) is None
        learner.wait(clock, AWAIT_TIMEOUT)  # nothing re-sent despite the nacks: the wait holds no longer
    else:
        clock.advance(grace)
    end = learner.r.end(finished=False, tick=True)
    assert end is not None and not end.complete and "the sim is done" in end.reason


def test_free_running_finish_waits_for_the_updates_still_allowed():
    clock = FakeClock()
    r = Receiver(False, clock)
    assert r.end(finished=True, updates_left=True) is None
    clock.advance(1.0)
    assert r.end(finished=True, updates_left=True) is None
    clock.advance(1.5)
    assert r.end(finished=True, updates_left=True).complete
    assert Receiver(False, clock).end(finished=True, updates_left=False).complete


def test_link_imports_neither_rclpy_nor_torch():
    import subprocess

    code = (
        "import sys, dac_ros.link, dac_ros.link.store, dac_ros.link.answers; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'torch')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_an_actor_answers_each_observation_once_and_holds_one_for_its_policy():
    from dac_ros.link.answers import Answers

    a: Answers[str, str] = Answers(size=3)
    assert a.again(0) is None and not a.hold("obs0", 0, 1, 1)  # the policy asked for is held: answer now
    a.answered(0, "act0")
    assert a.again(0) == "act0"  # a re-sent observation: the same answer again, no new draw
    assert a.hold("obs1", 1, 2, 1) and a.is_waiting(1) and not a.is_waiting(0)
    assert a.release(1) is None and a.is_waiting(1)  # still too old
    assert a.release(2) == "obs1" and not a.is_waiting(1)
    a.answered(1, "act1")
    for seq in (2, 3, 4):
        a.answered(seq, f"act{seq}")
    assert a.again(1) is None and a.again(4) == "act4"  # the oldest beyond `size` are forgotten
    assert not a.hold("obs9", 9, 0, 0)  # a free-running step asks for no version (0): answered now


def test_an_actor_s_run_ends_on_a_done_sim_with_every_step_or_the_learner_s_done():
    from dac_ros.link.answers import run_over

    assert run_over(False, "done", 100, 100, learner_done=False)  # a single pair's sim took every step
    assert not run_over(False, "done", 60, 100, learner_done=False)  # a fleet's sim ends with the learner
    assert run_over(False, "done", 60, 100, learner_done=True)
    assert not run_over(True, "done", 100, 100, learner_done=False)  # its own Status
    assert not run_over(False, "training", 100, 100, learner_done=True)
