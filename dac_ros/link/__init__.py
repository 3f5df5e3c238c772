"""The delivery protocol between the sims and the learner, as plain logic: no rclpy, no torch, the clock
injected (`now: Callable[[], float]`), so every rule is tested without DDS (tests/test_link.py).

- `Sender` (the sim's side): the log of published transitions and evaluations by seq, kept until the learner
  says it holds them durably; re-sends from a seq a learner asks for (go-back-N); the lockstep ack wait and its
  time-out; the rules for a sim that is done.
- `Batcher` (free-running transport): the sim's transitions in batches of at most BATCH_SIZE, flushed at that
  size, after BATCH_WINDOW s or at an episode's end; a batch is a carrier, each transition keeps its seq.
- `Receiver` (the learner's side): each actor's expected seq, duplicates, gaps, nacks with their repeats, the
  learner's position for the sims, and the run-end rules (when the sims are done, how long to wait for what is
  missing, and what counts as complete).
- `answers.Answers` (the actor's side of the step protocol): each Observation answered once, a re-sent one gets
  the cached Action; lockstep holds one until the policy version it asks for.

The nodes (sim_node/sim.py, sim_node/actor.py, learner_node/learner.py) only move messages: they hand what
arrives to these objects (the sim through `dac_ros.run.simloop.SimRun`) and publish what the decisions (the
dataclasses below) say. docs/ros.md, "Faults and restarts", gives
the protocol in prose.
"""

from dac_ros.link.batcher import BATCH_SIZE, BATCH_WINDOW, Batcher, chunks
from dac_ros.link.receiver import (
    AWAIT_NACKS,
    AWAIT_TIMEOUT,
    DONE_GRACE,
    FREE_DONE_GRACE,
    LOCKSTEP_DONE_GRACE,
    NACK_PERIOD,
    POSITION_EVERY,
    SEQ_WINDOW,
    Ack,
    End,
    FleetStats,
    Receipt,
    Receiver,
)
from dac_ros.link.sender import (
    LOG_LIMIT,
    REPLAY_BURST,
    REPLAY_WINDOW,
    TAIL_STALL,
    AckOutcome,
    Sender,
)

__all__ = [
    "AWAIT_NACKS",
    "AWAIT_TIMEOUT",
    "BATCH_SIZE",
    "BATCH_WINDOW",
    "DONE_GRACE",
    "FREE_DONE_GRACE",
    "LOCKSTEP_DONE_GRACE",
    "LOG_LIMIT",
    "NACK_PERIOD",
    "POSITION_EVERY",
    "REPLAY_BURST",
    "REPLAY_WINDOW",
    "SEQ_WINDOW",
    "TAIL_STALL",
    "Ack",
    "AckOutcome",
    "End",
    "Batcher",
    "FleetStats",
    "Receipt",
    "Receiver",
    "Sender",
    "chunks",
]
