"""Batched transport (free-running): dac_ros.link.Batcher's flushes, and the delivery protocol with batches as
carriers (a Sender and a Batcher per sim, a Receiver, a wire of batches the test controls, an injected clock), as
the nodes drive them; then the columnar dac_msgs/TransitionBatch conversion (no DDS: the generated message
classes only)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from fakes import FakeClock

from dac_ros.link import BATCH_SIZE, BATCH_WINDOW, Ack, Batcher, Receiver, Sender, chunks
from dac_ros.types import TRANSITION_WIRE, Header


def test_a_batch_flushes_at_its_size_in_order():
    b: Batcher[int] = Batcher(FakeClock())
    out = [b.add(i) for i in range(BATCH_SIZE + 3)]
    assert out[: BATCH_SIZE - 1] == [None] * (BATCH_SIZE - 1)
    assert out[BATCH_SIZE - 1] == list(range(BATCH_SIZE)) and out[BATCH_SIZE:] == [None] * 3
    assert len(b) == 3 and b.flush() == [BATCH_SIZE, BATCH_SIZE + 1, BATCH_SIZE + 2] and b.flush() is None


def test_a_batch_flushes_after_its_window_from_the_first_transition():
    clock = FakeClock()
    b: Batcher[int] = Batcher(clock)
    assert b.due() is None  # nothing collected
    b.add(0)
    clock.t += BATCH_WINDOW / 2
    b.add(1)
    assert b.due() is None
    clock.t += BATCH_WINDOW / 2 + 1e-6
    assert b.due() == [0, 1] and b.due() is None


def test_an_episode_end_flushes_at_once():
    b: Batcher[int] = Batcher(FakeClock())
    assert b.add(0) is None and b.add(1, end=True) == [0, 1]
    assert b.add(2, end=True) == [2]


def test_clear_and_chunks():
    b: Batcher[int] = Batcher(FakeClock(), size=4)
    b.add(0), b.add(1)
    assert b.clear() == 2 and b.flush() is None
    assert chunks(list(range(10)), 4) == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9]] and chunks([]) == []
    with pytest.raises(ValueError):
        Batcher(FakeClock(), size=0)


class BatchingSim:
    """A free-running sim node's use of a Sender and a Batcher; `wire`: the batches it published (seqs)."""

    def __init__(self, clock: FakeClock, actor: str = "actor0", size: int = BATCH_SIZE):
        self.s: Sender[int, int] = Sender(False, clock)
        self.b: Batcher[int] = Batcher(clock, size)
        self.actor, self.wire = actor, []

    def step(self, n: int = 1, end_every: int = 0) -> None:
        for _ in range(n):
            if self.s.paused:
                return
            seq = self.s.head
            if self.s.add(seq, seq):
                self.publish(self.b.add(seq, end=bool(end_every) and (seq + 1) % end_every == 0))

    def publish(self, batch: list[int] | None) -> None:
        if batch:
            self.wire.append(list(batch))

    def tick(self) -> None:
        self.publish(self.b.due())
        if self.s.paused:
            for batch in chunks(self.s.burst()):
                self.publish(batch)

    def ack(self, a: Ack) -> None:
        if a.actor_id != self.actor:
            return
        self.s.on_ack(1, a.next_seq, a.durable_seq, -1, a.nack, done=False, stepping=True)
        if self.s.replaying:
            self.b.clear()

    def take(self) -> list[list[int]]:
        out, self.wire = self.wire, []
        return out


class Learner:
    """A learner node's use of a Receiver for batches: each transition of a batch judged by its seq."""

    def __init__(self, clock: FakeClock):
        self.r = Receiver(False, clock, checkpointing=False)
        self.trained: dict[str, list[int]] = {}
        self.out: list[Ack] = []
        self.rejected: list[str] = []

    def deliver(self, actor: str, batch: list[int]) -> None:
        for seq in batch:
            receipt = self.r.receive(actor, seq)
            self.out += receipt.acks
            if receipt.verdict == "reject":
                self.rejected.append(receipt.kind)
            if not receipt.ok:
                continue
            self.trained.setdefault(actor, []).append(seq)
            if self.r.consumed_one(actor, seq, sum(map(len, self.trained.values())), 10**9):
                self.out.append(self.r.ack(actor, seq))

    def acks(self) -> list[Ack]:
        out, self.out = self.out, []
        return out


def test_seqs_stay_in_order_inside_and_across_batches_with_episode_ends():
    clock = FakeClock()
    sim, learner = BatchingSim(clock), Learner(clock)
    sim.step(200, end_every=45)  # episodes of 45 steps: batches end at 32, 45, 77, 90, ...
    clock.t += 2 * BATCH_WINDOW
    sim.tick()
    batches = sim.take()
    assert [s for b in batches for s in b] == list(range(200))
    assert all(len(b) <= BATCH_SIZE for b in batches) and [44] in [b[-1:] for b in batches]
    for b in batches:
        learner.deliver("actor0", b)
    assert learner.trained["actor0"] == list(range(200)) and learner.rejected == [] and learner.r.losses() == ""


def test_a_lost_batch_is_nacked_and_re_sent_from_the_log_in_batches():
    clock = FakeClock()
    sim, learner = BatchingSim(clock), Learner(clock)
    sim.step(100)  # [0..31] [32..63] [64..95] published, 96..99 collected
    first, lost, third = sim.take()
    assert lost == list(range(32, 64)) and len(sim.b) == 4
    learner.deliver("actor0", first)
    learner.deliver("actor0", third)  # seq 64 after 31: a gap; go-back-N asks for 32, drops 64..95 uncounted
    acks = learner.acks()
    assert [(a.nack, a.next_seq) for a in acks] == [(True, 32)] and learner.trained["actor0"] == list(range(32))
    for a in acks:
        sim.ack(a)
    assert sim.s.replaying and len(sim.b) == 0  # the collected 96..99 go again with the re-send, in order
    sim.step(5)  # paused while re-sending: no new step
    assert sim.s.head == 100
    sim.tick()
    resent = sim.take()
    assert [s for b in resent for s in b] == list(range(32, 100)) and all(len(b) <= BATCH_SIZE for b in resent)
    for b in resent:
        learner.deliver("actor0", b)
    sim.step(10)
    clock.t += 2 * BATCH_WINDOW
    sim.tick()
    for b in sim.take():
        learner.deliver("actor0", b)
    assert learner.trained["actor0"] == list(range(110))
    assert learner.rejected == [] and learner.r.losses() == "" and not learner.r.awaiting


def test_a_fleet_of_batching_sims_keeps_each_actors_seqs():
    clock = FakeClock()
    sims = [BatchingSim(clock, f"actor{i}") for i in range(3)]
    learner = Learner(clock)
    for _ in range(4):  # interleaved on the wire, a batch at a time
        for sim in sims:
            sim.step(20)
        clock.t += 2 * BATCH_WINDOW
        for sim in sims:
            sim.tick()
            for b in sim.take():
                learner.deliver(sim.actor, b)
    assert learner.trained == {f"actor{i}": list(range(80)) for i in range(3)} and learner.rejected == []


# ---- the message ------------------------------------------------------------------------------------
MSG = Path(__file__).resolve().parents[1] / "msgs" / "msg" / "TransitionBatch.msg"


def test_the_batch_message_is_the_wire_table_in_columns():
    fields = [line.split() for line in MSG.read_text().splitlines() if line.strip() and not line.startswith("#")]
    expected = [[kind if kind in ("string", "float32[]") else f"{kind}[]", name] for name, kind in TRANSITION_WIRE]
    assert fields == expected


def _transitions(n: int, obs_dim: int = 11, act_dim: int = 3):
    from dac_ros.types import Transition

    rng = np.random.default_rng(0)
    return [
        Transition(
            i,
            "actor2",
            i // 7,
            i % 7,
            5 + i,
            "Hopper-v5",
            rng.standard_normal(obs_dim, np.float32),
            rng.standard_normal(act_dim, np.float32),
            float(np.float32(0.25 * i)),
            float(np.float32(-i)),
            rng.standard_normal(obs_dim, np.float32),
            i % 7 == 6 and i % 2 == 0,
            i % 7 == 6 and i % 2 == 1,
        )
        for i in range(n)
    ]


@pytest.mark.parametrize("given", ["messages", "records"])
def test_a_batch_converts_to_the_same_transitions_as_one_message_each(given):
    """From Transition messages or from the records a free-running sim's batcher holds (what sim.py publishes)."""
    from dac_ros.ros.convert import batch_to_transitions, msg_to_transition, transition_to_msg, transitions_to_batch

    ts = [replace(t, header=Header(10**9 * t.seq + 7, "sim")) for t in _transitions(BATCH_SIZE)]
    msgs = [transition_to_msg(t) for t in ts]
    out = batch_to_transitions(transitions_to_batch(msgs if given == "messages" else ts))
    assert [t.header for t in out] == [t.header for t in ts]
    singles = [msg_to_transition(m) for m in msgs]
    assert len(out) == len(singles)
    for a, b in zip(out, singles):
        for name, _ in TRANSITION_WIRE:
            x, y = getattr(a, name), getattr(b, name)
            if isinstance(y, np.ndarray):
                assert x.dtype == y.dtype and np.array_equal(x, y), name
            else:
                assert type(x) is type(y) and x == y, name
    assert batch_to_transitions(transitions_to_batch([])) == []


def test_a_batch_whose_columns_fit_no_rows_is_marked_ragged():
    from dac_ros.ros.convert import BatchColumns, transition_to_msg, transitions_to_batch

    m = transitions_to_batch([transition_to_msg(t) for t in _transitions(4)])
    m.obs = m.obs[:-1]  # 43 values for 4 rows
    m.reward = m.reward[:3]
    cols = BatchColumns(m)
    assert sorted(cols.ragged) == ["obs", "reward"] and cols.cols["obs"].shape == (4, 0)
    rows = cols.rows()
    assert [t.seq for t in rows] == [0, 1, 2, 3] and rows[0].obs.shape == (0,)  # the checker refuses each row
