"""The phases of a run and its time left, shown on the progress line of `dac-train` and `dac-launch` from the first
second: the compile (compile=true), the demonstrations (read from a file or received on the stream), the support
estimate (DAC's RND fit, Eq. 14: epoch k of rnd_epochs with its loss), the warm-up (uniform actions, no updates)
and training.

The time left counts every phase still ahead. Each phase's rate is measured: the current phase's in this run
(once it has run at least a second), the others' in the last run of the same task, algorithm, config and torch
thread count on this machine, kept in `<cache folder>/timings.json`. A phase with no measured rate yet (the
first run of a config) is named on the line instead of being guessed.

The cache folder (`cache_folder`: $DAC_CACHE_DIR, else $XDG_CACHE_HOME/dac_ros, else ~/.cache/dac_ros) also
holds torch's own compile caches (inductor's FX graph cache and AOTAutograd's cache, in `inductor/`), so a
second run of a task compiles in seconds (`use_compile_cache`; a TORCHINDUCTOR_CACHE_DIR set by the user is
kept)."""

from __future__ import annotations

import hashlib
import json
import math
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dac_ros.files import atomic_write

PHASES = ("compile", "demonstrations", "support", "warmup", "training")
"""The phases in the order a run goes through them (each one only where the run has it)."""
LABELS = {
    "compile": "compile",
    "demonstrations": "demonstrations",
    "support": "support estimate",
    "warmup": "warm-up",
    "training": "training",
}


def cache_folder() -> Path:
    """The project's cache folder: $DAC_CACHE_DIR, else $XDG_CACHE_HOME/dac_ros, else ~/.cache/dac_ros."""
    if os.environ.get("DAC_CACHE_DIR"):
        return Path(os.environ["DAC_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "dac_ros"


def use_compile_cache() -> str:
    """Point torch's compile caches (inductor's FX graph cache, AOTAutograd's cache) at `<cache folder>/inductor`
    unless TORCHINDUCTOR_CACHE_DIR is set already; returns the folder in use. Call it before the first compile
    (inductor reads the variable then, and so do its compile workers)."""
    if not os.environ.get("TORCHINDUCTOR_CACHE_DIR"):
        os.environ["TORCHINDUCTOR_CACHE_DIR"] = str(cache_folder() / "inductor")
    return os.environ["TORCHINDUCTOR_CACHE_DIR"]


def timing_key(task: str, algorithm: str, config: Any, threads: int) -> str:
    """The runs whose rates are comparable: task, algorithm, a digest of the algorithm's config, torch threads."""
    text = json.dumps(config, sort_keys=True, default=str)
    return f"{task} {algorithm} {hashlib.sha1(text.encode()).hexdigest()[:12]} threads={threads}"


class Timings:
    """Seconds per unit of each phase (compile: per compile; demonstrations: per set; support: per epoch and
    demonstration transition; warm-up and training: per environment step) measured in earlier runs, one entry
    per `timing_key`, in a JSON file. Reading or writing it never fails a run."""

    def __init__(self, key: str, path: str | Path | None = None):
        self.key = key
        self.path = Path(path) if path is not None else cache_folder() / "timings.json"
        self.rates: dict[str, float] = {}
        self.measured: dict[str, float] = {}
        """This run's measurements, written back by `save`."""
        try:
            entry = json.loads(self.path.read_text()).get(key, {})
            self.rates = {k: float(v) for k, v in entry.items() if isinstance(v, int | float) and v > 0}
        except (OSError, ValueError, AttributeError):
            pass

    def rate(self, phase: str) -> float | None:
        """Seconds per unit of `phase`: this run's measurement, else an earlier run's, else None."""
        return self.measured.get(phase, self.rates.get(phase))

    def record(self, phase: str, seconds_per_unit: float) -> None:
        if seconds_per_unit > 0 and math.isfinite(seconds_per_unit):
            self.measured[phase] = seconds_per_unit

    def save(self) -> None:
        """Merge this run's measurements into the file (atomically; a concurrent writer may win, never corrupt)."""
        if not self.measured:
            return
        try:
            try:
                table = json.loads(self.path.read_text())
                if not isinstance(table, dict):
                    table = {}
            except (OSError, ValueError):
                table = {}
            table[self.key] = {**table.get(self.key, {}), **self.measured}
            with atomic_write(self.path) as f:
                json.dump(table, f, indent=1, sort_keys=True)
        except OSError:
            pass


class Phases:
    """The current phase of one run (name, units done of its total, a detail such as the support fit's loss) and
    the time left over it and the phases ahead. `ahead` (set by the owner) lists the phases still to come as
    (phase, units, scale): the time left of each is units * scale * its rate. Safe to update from one thread and
    read from another (the learner fits its demonstrations off its executor)."""

    def __init__(self, timings: Timings, clock: Callable[[], float] = time.monotonic):
        self.timings, self.clock = timings, clock
        self.name = ""
        self.total = 0.0
        self.done = 0.0
        self.scale = 1.0
        self.detail = ""
        self.started = clock()
        self.record_as: dict[str, str] = {}
        """Phase -> the name its rate is recorded under (a first compile: `compile_cold`, see RunSession)."""
        self._lock = threading.Lock()

    def enter(self, name: str, total: float = 1.0, detail: str = "", scale: float = 1.0) -> bool:
        """Begin phase `name` (the previous one ends: its rate is recorded). False when it is the current one."""
        with self._lock:
            if name == self.name:
                return False
            self._end()
            self.name, self.total, self.done, self.scale, self.detail = name, float(total), 0.0, scale, detail
            self.started = self.clock()
            return True

    def advance(self, done: float, detail: str | None = None) -> None:
        with self._lock:
            self.done = float(done)
            if detail is not None:
                self.detail = detail

    def finish(self) -> None:
        """The current phase ended (the run stops): its rate is recorded and the timings saved."""
        with self._lock:
            self._end()
            self.name = ""
        self.timings.save()

    def _end(self) -> None:
        if self.name and self.done > 0:
            elapsed = self.clock() - self.started
            if elapsed > 0:
                self.timings.record(self.record_as.get(self.name, self.name), elapsed / (self.done * self.scale))
        if self.name:
            self.timings.save()

    def current_rate(self) -> float | None:
        """Seconds per unit of the current phase: measured in this run once it ran a second, else the last run's."""
        elapsed = self.clock() - self.started
        if self.done > 0 and elapsed >= 1.0:
            return elapsed / (self.done * self.scale)
        return self.timings.rate(self.name)

    def left(self, ahead: list[tuple[str, float, float]]) -> tuple[float, list[str]]:
        """(seconds left in the current phase and the phases `ahead`, the phases among them without a measured
        rate: their time is not in the seconds)."""
        seconds, unknown = 0.0, []
        with self._lock:
            name, total, done, scale = self.name, self.total, self.done, self.scale
            elapsed = self.clock() - self.started
            rate = self.current_rate() if name else None
        if name:
            if rate is None:
                unknown.append(name)
            elif done > 0 and elapsed >= 1.0:
                seconds += max(total - done, 0.0) * scale * rate
            else:  # nothing measured in this run yet: the last run's duration, less what has passed
                seconds += max(total * scale * rate - elapsed, 0.0)
        for phase, units, phase_scale in ahead:
            if units <= 0 or phase == name:
                continue
            r = self.timings.rate(phase)
            if r is None:
                unknown.append(phase)
            else:
                seconds += units * phase_scale * r
        return seconds, unknown

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return {
                "phase": self.name,
                "phase_done": self.done,
                "phase_total": self.total,
                "phase_detail": self.detail,
                "phase_elapsed": self.clock() - self.started,
            }


def duration(seconds: float) -> str:
    """12s, 4m, 1.5h."""
    if seconds != seconds:
        return "-"
    return (
        f"{seconds / 3600:.1f}h" if seconds >= 5400 else f"{seconds / 60:.0f}m" if seconds >= 90 else f"{seconds:.0f}s"
    )


def left_text(seconds: float, unknown: list[str] | str) -> str:
    """`~4m left` (every phase ahead measured), `4m+ left (not measured yet: warm-up, training)` (those phases'
    time not counted), `time left not measured yet (...)`, or `- left`."""
    if isinstance(unknown, str):
        unknown = [u for u in unknown.split(",") if u]
    if seconds != seconds:
        return "- left"
    if not unknown:
        return f"~{duration(seconds)} left"
    names = ", ".join(LABELS.get(u, u) for u in unknown)
    if seconds < 1.0:
        return f"time left not measured yet ({names})"
    return f"{duration(seconds)}+ left (not measured yet: {names})"


EXPLAINED = (
    "time left: estimated from measured rates, this run's for the current phase and the last run's of this "
    "config for the phases ahead"
)
"""Said once at the start of a run, beside the timings file."""
