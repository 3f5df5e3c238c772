"""Free-running transport: the sim's transitions travel to the learner in batches (dac_msgs/TransitionBatch on
/dac/transition_batches), each one message instead of one per transition, which is what a free-running learner
spends its CPU on (docs/ros.md, "Batched transport"). A batch is only a carrier: every transition in it keeps its
own seq, and the Sender's log, re-sends and the Receiver's go-back-N rules apply to each as if it came alone.
Lockstep stays one transition per message (the sim waits for each ack). Pure logic with an injected clock."""

from __future__ import annotations

from collections.abc import Callable
from typing import Generic, TypeVar

BATCH_SIZE = 32
"""A batch is published once it holds this many transitions."""
BATCH_WINDOW = 0.02
"""... or once its first transition has waited this many seconds (checked on the sim's 10 ms tick), or at the
end of an episode, whichever comes first; also when the sim finishes or is done."""

P = TypeVar("P")


class Batcher(Generic[P]):
    """Collects one sender's transitions (in seq order) into batches; each method returns the batch to publish
    now, or None."""

    def __init__(self, now: Callable[[], float], size: int = BATCH_SIZE, window: float = BATCH_WINDOW):
        if size < 1:
            raise ValueError(f"batch size {size}: at least 1")
        self.now, self.size, self.window = now, size, window
        self.items: list[P] = []
        self.since = 0.0

    def add(self, payload: P, end: bool = False) -> list[P] | None:
        """A transition to send; `end`: the last of its episode (terminated or truncated): flushed at once."""
        if not self.items:
            self.since = self.now()
        self.items.append(payload)
        return self.flush() if end or len(self.items) >= self.size else None

    def due(self) -> list[P] | None:
        """The periodic check: the batch when its first transition waited BATCH_WINDOW."""
        if self.items and self.now() - self.since >= self.window:
            return self.flush()
        return None

    def flush(self) -> list[P] | None:
        """What is collected, now (None when nothing)."""
        if not self.items:
            return None
        out, self.items = self.items, []
        return out

    def clear(self) -> int:
        """Drop what is collected (a re-send from the log begins, which sends it again in order); the count."""
        n, self.items = len(self.items), []
        return n

    def __len__(self) -> int:
        return len(self.items)


def chunks(payloads: list[P], size: int = BATCH_SIZE) -> list[list[P]]:
    """`payloads` (a re-send burst) in batches of at most `size`, in order."""
    return [payloads[i : i + size] for i in range(0, len(payloads), size)]
