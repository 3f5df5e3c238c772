"""The learner's statistics over a run as a CSV (`RunConfig.train_stats`): what the algorithm's updates report
(losses, DAC's support estimate on the replay states, its KL reward, the policy's log std, SAC's temperature,
...), one mean per statistic over each window (k * interval - interval, k * interval] of environment steps
(`train_stats_interval`).

Long format, one row per (window, statistic): task, algorithm, seed, env_step (the step of the window's last
report: the window's end in lockstep; earlier for the last window of a stopped run, or free-running),
update_step, updates (how many transitions' updates the mean is over), stat, mean, commit. The mean is over the
last update each transition made due (K = 1 in every Table 1 configuration, so over every update). A resumed
run drops the rows past its checkpoint (`RunSession.resume`), as it does with the evaluation rows, so a killed
and resumed run has each window once; a window a kill cut short is written after the resume over the updates
since it. `read_train_stats` reads a file back as {stat: (env_steps, means)}."""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Any

import numpy as np

STATS_FIELDS = ["task", "algorithm", "seed", "env_step", "update_step", "updates", "stat", "mean", "commit"]


class TrainStats:
    """Accumulates the statistics of each report and appends a window's means at its end."""

    def __init__(self, path: str | os.PathLike, task: str, algorithm: str, seed: int, interval: int, commit: str = ""):
        if interval < 1:
            raise ValueError(f"train_stats_interval must be >= 1, got {interval}")
        self.path, self.interval = Path(path), int(interval)
        self.task, self.algorithm, self.seed, self.commit = task, algorithm, int(seed), commit
        self.restart()

    def restart(self) -> None:
        """Start over with no window open (a fresh run; a resumed one at its checkpoint's step, whose rows past
        that step the session dropped)."""
        self.sums: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self.end = self.env_step = self.update_step = 0

    def add(self, stats: dict[str, Any], env_step: int, update_step: int) -> bool:
        """One report's statistics, in the window (end - interval, end] of its step (tensors stay tensors until
        the window's rows are written: no sync per update); True when rows were written."""
        end = -(-int(env_step) // self.interval) * self.interval
        wrote = False
        if self.sums and end != self.end:  # the open window saw no report at its last step
            wrote = self.flush()
        self.end, self.env_step, self.update_step = end, int(env_step), int(update_step)
        for k, v in stats.items():
            v = v.detach() if hasattr(v, "detach") else float(v)
            self.sums[k] = self.sums[k] + v if k in self.sums else v
            self.counts[k] = self.counts.get(k, 0) + 1
        if env_step == end:
            wrote = self.flush() or wrote
        return wrote

    def flush(self) -> bool:
        """Write the open window's rows (labelled with the step of its last report) and close it."""
        if not self.sums:
            return False
        self.write(self.env_step, self.update_step)
        self.sums, self.counts = {}, {}
        return True

    def write(self, env_step: int, update_step: int) -> None:
        rows = []
        for k in sorted(self.sums):
            total = self.sums[k]
            mean = float(np.mean(total.float().cpu().numpy() if hasattr(total, "cpu") else total)) / self.counts[k]
            rows.append(
                {
                    "task": self.task,
                    "algorithm": self.algorithm,
                    "seed": self.seed,
                    "env_step": int(env_step),
                    "update_step": int(update_step),
                    "updates": self.counts[k],
                    "stat": k,
                    "mean": f"{mean:.7g}",
                    "commit": self.commit,
                }
            )
        self.path.parent.mkdir(parents=True, exist_ok=True)
        new = not self.path.exists() or self.path.stat().st_size == 0
        with self.path.open("a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=STATS_FIELDS)
            if new:
                w.writeheader()
            w.writerows(rows)


def read_train_stats(path: str | os.PathLike) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{stat: (env_steps, means)} of one run's train-stats CSV, in step order; ValueError naming the file
    and the line of a row that does not parse."""
    by_stat: dict[str, list[tuple[int, float]]] = {}
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in ("env_step", "stat", "mean") if c not in (reader.fieldnames or [])]
        if missing:
            raise ValueError(f"{path}: not a train-stats CSV (no column {', '.join(missing)})")
        for r in reader:
            try:
                by_stat.setdefault(r["stat"], []).append((int(r["env_step"]), float(r["mean"])))
            except (TypeError, ValueError):
                raise ValueError(f"{path}:{reader.line_num}: bad row {r}") from None
    return {k: (np.array([s for s, _ in sorted(v)]), np.array([m for _, m in sorted(v)])) for k, v in by_stat.items()}
