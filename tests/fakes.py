"""Stand-ins shared by the tests that drive the library's protocol without DDS (test_link, test_batch,
test_simrun, test_learnerrun): an injected clock, and the base of a wire that records what a node would
publish."""

from __future__ import annotations

from typing import Any


class FakeClock:
    """A monotonic clock that moves only when told: the protocol's `clock` argument."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t

    def advance(self, seconds: float) -> None:
        self.t += seconds


class RecordingWire:
    """Records a run's calls as (kind, payload) in `events`; each node's wire adds its own publishers."""

    def __init__(self) -> None:
        self.events: list[tuple[str, Any]] = []

    def set_state(self, state: str) -> None:
        self.events.append(("state", state))

    def info(self, line: str) -> None:
        self.events.append(("info", line))

    def warning(self, line: str) -> None:
        self.events.append(("warning", line))

    def error(self, line: str) -> None:
        self.events.append(("error", line))

    def take(self, kind: str) -> list[Any]:
        """The payloads of `kind` since the last take (all kinds are cleared)."""
        out = [p for k, p in self.events if k == kind]
        self.events.clear()
        return out
