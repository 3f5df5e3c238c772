"""A RecordingStream with the times of what is logged next, and scalars buffered per entity and sent as
columns (one `rr.log` costs 50-600 us here; one `send_columns` per entity and flush costs about that)."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import rerun as rr


def is_tensor(v: Any) -> bool:
    return hasattr(v, "detach") and hasattr(v, "dim")


def to_floats(values: Sequence[Any]) -> list[float]:
    """Python floats of scalars that may be torch tensors; one device sync for all tensors."""
    tensors = [i for i, v in enumerate(values) if is_tensor(v)]
    out = [float("nan")] * len(values)
    if tensors:
        import torch

        stacked = torch.stack([values[i].detach().reshape(()).float() for i in tensors]).cpu().tolist()
        for i, x in zip(tensors, stacked):
            out[i] = float(x)
    for i, v in enumerate(values):
        if not is_tensor(v):
            out[i] = float(v)
    return out


class Stream:
    """`rec` plus the current times (`set_times`) and the scalar buffer (`scalar`, `flush_scalars`).

    Timelines: `env_step`, `update_step`, `sim_frame` (sequences) and `wall_time` (a timestamp)."""

    def __init__(self, rec: rr.RecordingStream, node: str):
        self.rec, self.node = rec, node
        self.times: dict[str, int] = {}
        self.wall = 0.0
        # per (entity, timelines): rows of (times, wall time, value)
        self._scalars: dict[tuple[str, tuple[str, ...]], list[tuple[tuple[int, ...], float, float]]] = {}
        self._warned: set[str] = set()

    def set_times(
        self, env_step: int | None = None, update_step: int | None = None, sim_frame: int | None = None
    ) -> None:
        """The times of what is logged next (buffered scalars and direct `log` calls alike)."""
        self.times = {
            k: int(v)
            for k, v in (("env_step", env_step), ("update_step", update_step), ("sim_frame", sim_frame))
            if v is not None
        }
        self.wall = time.time()
        rec = self.rec
        rec.reset_time()  # timelines are stateful per stream: drop those of the previous call
        for k, v in self.times.items():
            rec.set_time(k, sequence=v)
        rec.set_time("wall_time", timestamp=self.wall)

    def set_env_step_buffered(self, env_step: int) -> None:
        """The cheap form of `set_times(env_step=...)` for buffered scalars only (the stream's own times,
        which direct `log` calls use, stay as they were)."""
        self.times, self.wall = {"env_step": int(env_step)}, time.time()

    def scalar(self, path: str, value: float) -> None:
        key = (path, tuple(self.times))
        self._scalars.setdefault(key, []).append((tuple(self.times.values()), self.wall, float(value)))

    def flush_scalars(self) -> None:
        buf, self._scalars = self._scalars, {}
        for (path, timelines), rows in buf.items():
            idx = [
                rr.TimeColumn(name, sequence=np.array([r[0][i] for r in rows], dtype=np.int64))
                for i, name in enumerate(timelines)
            ]
            idx.append(rr.TimeColumn("wall_time", timestamp=np.array([r[1] for r in rows])))
            self.rec.send_columns(path, indexes=idx, columns=rr.Scalars.columns(scalars=np.array([r[2] for r in rows])))

    def log(self, path: str, archetype: Any, *, static: bool = False) -> None:
        self.rec.log(path, archetype, static=static)

    def send_columns(self, path: str, indexes: list[Any], columns: Any) -> None:
        self.rec.send_columns(path, indexes=indexes, columns=columns)

    def warn_once(self, key: str, text: str) -> None:
        """A warning in /<node>/log, once per `key`, at the times of the data that caused it."""
        if key not in self._warned:
            self._warned.add(key)
            self.rec.log(f"{self.node}/log", rr.TextLog(str(text), level="WARN"))
