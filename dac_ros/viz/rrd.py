"""Reading recordings back (tests, scripts) with Rerun's own .rrd reader, rerun.chunk.RrdReader: the data
as plain Python lists per entity (`load_rrd`), and the layout a process sent (`load_blueprint`)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any


@dataclass
class Rows:
    """One entity's rows: per timeline a list of times (None where a row lacks it), per component a list."""

    times: dict[str, list[int | None]] = field(default_factory=dict)
    components: dict[str, list[Any]] = field(default_factory=dict)
    static: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return max((len(v) for v in self.components.values()), default=0)

    def series(self, timeline: str = "env_step", component: str = "Scalars:scalars") -> list[tuple[int, Any]]:
        """(time, value) pairs sorted by time, value the component's batch (list) at that row."""
        times, values = self.times.get(timeline, []), self.components.get(component, [])
        return sorted(((t, v) for t, v in zip(times, values) if t is not None and v is not None), key=lambda x: x[0])

    def last(self, component: str) -> Any:
        """The component's last logged value (static or not), or None."""
        if component in self.static:
            return self.static[component]
        values = [v for v in self.components.get(component, []) if v is not None]
        return values[-1] if values else None


@dataclass
class LoadedRecording:
    recording_ids: set[str]
    application_ids: set[str]
    entities: dict[str, Rows]
    blueprints: int = 0

    def scalars(self, entity: str, timeline: str = "env_step") -> list[tuple[int, float]]:
        """(time, value) of a Scalars entity with one value per row."""
        rows = self.entities.get("/" + entity.strip("/"))
        if rows is None:
            raise KeyError(f"no entity {entity!r} in the recording; have {sorted(self.entities)[:40]}")
        return [(t, v[0]) for t, v in rows.series(timeline) if len(v) == 1]


def _paths(paths: str | os.PathLike | Sequence[str | os.PathLike]) -> list[str | os.PathLike]:
    return [paths] if isinstance(paths, (str, os.PathLike)) else list(paths)


def _column_values(col, field_) -> list[Any]:
    import pyarrow as pa

    if pa.types.is_timestamp(field_.type) or pa.types.is_duration(field_.type):
        col = col.cast(pa.int64())
    return col.to_pylist()


def _read_store(reader, store, entities: dict[str, Rows]) -> None:
    """Append every chunk of `store` to `entities`, row-aligned per entity."""
    for chunk in reader.stream(store=store):
        rb = chunk.to_record_batch()
        rows = entities.setdefault(chunk.entity_path, Rows())
        n = rb.num_rows
        if chunk.is_static:
            for i, f in enumerate(rb.schema):
                if (f.metadata or {}).get(b"rerun:kind") == b"data":
                    vals = _column_values(rb.column(i), f)
                    if vals:
                        rows.static[f.name] = vals[-1]
            continue
        known = len(rows)
        seen_t, seen_c = set(), set()
        for i, f in enumerate(rb.schema):
            kind = (f.metadata or {}).get(b"rerun:kind")
            if kind == b"index":
                lst = rows.times.setdefault(f.name, [None] * known)
                lst.extend(_column_values(rb.column(i), f))
                seen_t.add(f.name)
            elif kind == b"data":
                lst = rows.components.setdefault(f.name, [None] * known)
                lst.extend(_column_values(rb.column(i), f))
                seen_c.add(f.name)
        for name, lst in rows.times.items():
            if name not in seen_t:
                lst.extend([None] * n)
        for name, lst in rows.components.items():
            if name not in seen_c:
                lst.extend([None] * n)


def load_rrd(paths: str | os.PathLike | Sequence[str | os.PathLike]) -> LoadedRecording:
    """Read one or more .rrd files (e.g. a run's part files) with rerun.chunk.RrdReader into plain Python
    lists per entity; rows of all files are concatenated (what the viewer does for one recording id)."""
    from rerun.chunk import RrdReader

    rec_ids, app_ids, blueprints = set(), set(), 0
    entities: dict[str, Rows] = {}
    for p in _paths(paths):
        reader = RrdReader(os.fspath(p))
        recs = reader.recordings()
        blueprints += len(reader.blueprints())
        for r in recs:
            rec_ids.add(r.recording_id)
            app_ids.add(r.application_id)
        for store in recs:
            _read_store(reader, store, entities)
    return LoadedRecording(rec_ids, app_ids, entities, blueprints)


@dataclass
class View:
    """One view of a sent layout."""

    name: str
    kind: str  # the viewer's class identifier: TimeSeries, 3D, TextLog, ...
    origin: str
    contents: list[str]  # the entity query, e.g. ['+ /learner/loss/q'] ('$origin/**' unless given)
    tracking: str | None = None  # 3D views: the entity the camera follows


def load_blueprint(paths: str | os.PathLike | Sequence[str | os.PathLike]) -> dict[str, View]:
    """The views of the layout sent in these .rrd files, by display name ({} when none was sent; where
    several files sent one, views of the same name are those of the last file)."""
    from rerun.chunk import RrdReader

    entities: dict[str, Rows] = {}
    for p in _paths(paths):
        reader = RrdReader(os.fspath(p))
        for store in reader.blueprints():
            _read_store(reader, store, entities)

    def one(value: Any) -> Any:
        return value[0] if isinstance(value, list) and len(value) == 1 else value

    views: dict[str, View] = {}
    for path, rows in entities.items():
        parts = path.strip("/").split("/")
        if len(parts) != 2 or parts[0] != "view":
            continue
        name = one(rows.last("ViewBlueprint:display_name"))
        if name is None:
            raise ValueError(f"layout entity {path}: a view without ViewBlueprint:display_name")
        contents = entities.get(f"{path}/ViewContents", Rows()).last("ViewContents:query") or []
        eye = entities.get(f"{path}/EyeControls3D", Rows()).last("EyeControls3D:tracking_entity")
        views[name] = View(
            name,
            one(rows.last("ViewBlueprint:class_identifier")),
            one(rows.last("ViewBlueprint:space_origin")),
            list(contents),
            one(eye),
        )
    return views
