"""What the robot is commanded (docs/robot.md, "Safety"): every command is clipped to its joint's limits and,
with `max_rate`, changes by at most max_rate / rate_hz per step from the last command sent; the hold command
(sent when the actor's answer is late, the learner went away, an e-stop is engaged, or during a reset) is zero or
the last command sent, as declared, and goes out as it is."""

from __future__ import annotations

import numpy as np

from dac_ros.robot.config import ActionConfig


class CommandLimiter:
    def __init__(self, cfg: ActionConfig, rate_hz: float):
        self.cfg = cfg
        self.lower = np.asarray(cfg.lower, np.float64)
        self.upper = np.asarray(cfg.upper, np.float64)
        self.max_step = None if cfg.max_rate is None else np.asarray(cfg.max_rate, np.float64) / rate_hz
        self.last = np.clip(np.zeros(len(cfg.joints)), self.lower, self.upper)
        """The last command sent (before any: zero, or the limit nearest to it)."""
        self.clipped = 0
        """Commands changed by a limit or the rate limit."""

    def limit(self, action: np.ndarray) -> np.ndarray:
        """The command for `action`: within the limits, within the rate limit of the last command; it becomes
        the last command sent. Non-finite values: ValueError (the caller holds instead)."""
        a = np.asarray(action, np.float64).reshape(-1)
        if a.shape != self.last.shape:
            raise ValueError(f"action has {a.size} values, the bridge commands {self.last.size} joint(s)")
        if not np.isfinite(a).all():
            raise ValueError("action has non-finite values")
        out = np.clip(a, self.lower, self.upper)
        if self.max_step is not None:
            out = np.clip(out, self.last - self.max_step, self.last + self.max_step)
            out = np.clip(out, self.lower, self.upper)
        if not np.array_equal(out, a):
            self.clipped += 1
        self.last = out
        return out.copy()

    def hold(self) -> np.ndarray:
        """The hold command (zero, or the last command sent); it becomes the last command sent."""
        if self.cfg.hold == "zero":
            self.last = np.zeros_like(self.last)
        return self.last.copy()
