"""The sender's log in the sim's checkpoint: transitions as JSON objects (the sim checkpoints as JSON)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from dac_ros.types import NO_HEADER, TRANSITION_WIRE, Header, Transition

_TO_JSON: dict[str, Callable[[Any], Any]] = {
    "float32[]": lambda a: np.asarray(a, np.float32).tolist(),
    "uint64": int,
    "int64": int,
    "uint32": int,
    "string": str,
    "float32": float,
    "bool": bool,
    "std_msgs/Header": lambda h: [int(h.stamp_ns), str(h.frame_id)],
}
_FROM_JSON: dict[str, Callable[[Any], Any]] = {
    **_TO_JSON,
    "float32[]": lambda a: np.asarray(a, np.float32),
    "std_msgs/Header": lambda h: Header(int(h[0]), str(h[1])),
}
_ABSENT = {"header": [NO_HEADER.stamp_ns, NO_HEADER.frame_id]}
"""Fields a log written before them lacks, and the value they then take."""


def transition_to_json(t: Transition) -> dict:
    """`t` as a JSON object, field by field from the wire table (types.TRANSITION_WIRE)."""
    return {name: _TO_JSON[kind](getattr(t, name)) for name, kind in TRANSITION_WIRE}


def transition_from_json(d: dict) -> Transition:
    return Transition(
        **{name: _FROM_JSON[kind](d[name] if name in d else _ABSENT[name]) for name, kind in TRANSITION_WIRE}
    )
