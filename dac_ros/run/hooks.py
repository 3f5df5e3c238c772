"""Observers of a run session (`dac_ros.run.session.RunSession`): Rerun logging, progress lines, the expert
trainer's selection and tests attach here instead of wrapping the session's objects. Every method is a
no-op by default; a hook overrides what it needs. The session calls them on the thread that trains (the
learner node's support fit, and so its `on_phase` calls, run on a thread of their own)."""

from __future__ import annotations

from typing import Any


class RunHooks:
    """Base class of a session observer."""

    def on_start(self, run: Any, algo_config: Any, demo_stats: dict[str, float]) -> None:
        """The session is set up (`run`: RunConfig, resumed or fresh; demonstrations set when it has any)."""

    def on_phase(self, progress: dict[str, Any]) -> None:
        """A phase began or moved on (`dac_ros.run.phases`: the compile, the demonstrations read or received,
        each epoch of the support fit, the warm-up, training); `progress` is `RunSession.progress()`."""

    def on_progress(self, progress: dict[str, Any]) -> None:
        """During the warm-up and training, after a transition, at most once a second: `RunSession.progress()`."""

    def on_demonstrations(self, update_step: int, env_step: int, demo_stats: dict[str, float]) -> None:
        """Demonstrations were set (DAC: the RND support estimate is fitted; `demo_stats` carries
        `rnd/support_on_demos` then)."""

    def on_sim_step(self, loop: Any, request: Any, outcome: Any) -> None:
        """In-process runs only: one `SimLoop.request()` / `feed()` cycle (the sim node logs its own)."""

    def on_learner(
        self, update_step: int, env_step: int, stats: dict[str, Any], replay_size: int, policy_version: int
    ) -> None:
        """After the updates one transition made due, with the last update's statistics."""

    def on_episode(self, record: Any) -> None:
        """A training episode ended (`dac_ros.run.evaluation.EpisodeRecord`)."""

    def on_evaluation(self, record: Any) -> None:
        """An evaluation of the Section 5.1 protocol was recorded (`EvaluationRecord`)."""

    def on_checkpoint(self, path: str, env_step: int) -> None:
        """A checkpoint was written."""

    def on_close(self) -> None:
        """The session ends (normally or on a stop): flush what is buffered."""
