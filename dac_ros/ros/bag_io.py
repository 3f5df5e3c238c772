"""rclpy side of the bag tools: QoS profiles as rosbag2 stores them, the QoS the player offers and the
recorder requests, and message classes by type name. The bag format itself is dac_ros.bags (no rclpy);
topic names and the subscribers' QoS are dac_ros.ros.topics.
"""

from __future__ import annotations

import importlib

from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

from dac_ros.bags import INFINITE_DURATION


def player_qos(depth: int) -> QoSProfile:
    """What `dac-bag play` offers on a topic with `depth` messages: reliable + transient_local + keep_last(depth),
    so a subscriber that joins after the player has published still receives every message (while the
    player lives), and volatile or best-effort subscribers are compatible as well.

    Not keep_all: Fast DDS keeps at most 5000 samples (its default resource limit) of a keep_all
    transient_local writer for late joiners, silently the newest; keep_last(depth) keeps all `depth`."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(1, int(depth)),
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


_HISTORY = {
    HistoryPolicy.SYSTEM_DEFAULT: "system_default",
    HistoryPolicy.KEEP_LAST: "keep_last",
    HistoryPolicy.KEEP_ALL: "keep_all",
}
_RELIABILITY = {
    ReliabilityPolicy.SYSTEM_DEFAULT: "system_default",
    ReliabilityPolicy.RELIABLE: "reliable",
    ReliabilityPolicy.BEST_EFFORT: "best_effort",
}
_DURABILITY = {
    DurabilityPolicy.SYSTEM_DEFAULT: "system_default",
    DurabilityPolicy.TRANSIENT_LOCAL: "transient_local",
    DurabilityPolicy.VOLATILE: "volatile",
}
_LIVELINESS = {
    LivelinessPolicy.SYSTEM_DEFAULT: "system_default",
    LivelinessPolicy.AUTOMATIC: "automatic",
    LivelinessPolicy.MANUAL_BY_TOPIC: "manual_by_topic",
}


def _duration_dict(d: Duration) -> dict:
    ns = d.nanoseconds
    if ns >= INFINITE_DURATION["sec"] * 10**9:
        return dict(INFINITE_DURATION)
    return {"sec": ns // 10**9, "nsec": ns % 10**9}


def qos_to_rosbag2(p: QoSProfile) -> dict:
    """An rclpy QoS profile (e.g. a publisher's, from the graph) in the rosbag2 v9 form."""
    return {
        "history": _HISTORY.get(p.history, "unknown"),
        "depth": int(p.depth),
        "reliability": _RELIABILITY.get(p.reliability, "unknown"),
        "durability": _DURABILITY.get(p.durability, "unknown"),
        "deadline": _duration_dict(p.deadline),
        "lifespan": _duration_dict(p.lifespan),
        "liveliness": _LIVELINESS.get(p.liveliness, "unknown"),
        "liveliness_lease_duration": _duration_dict(p.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(p.avoid_ros_namespace_conventions),
    }


def recorder_qos(offered: list[QoSProfile]) -> QoSProfile:
    """rosbag2's adapt_request_to_offers: reliable only when every publisher offers reliable, and
    transient_local only when every publisher offers it (so latched messages are received); keep_all so
    the recorder itself drops nothing."""
    reliable = bool(offered) and all(p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
    latched = bool(offered) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def message_class(type_name: str):
    """The generated Python class of `type_name` ('pkg/msg/Type'); ValueError naming it when unknown."""
    parts = type_name.split("/")
    if len(parts) != 3:
        raise ValueError(f"{type_name!r} is not a message type name (pkg/msg/Type)")
    pkg, ns, name = parts
    try:
        return getattr(importlib.import_module(f"{pkg}.{ns}"), name)
    except (ImportError, AttributeError):
        raise ValueError(
            f"unknown message type {type_name}: no Python module {pkg}.{ns} with {name} "
            "(is the interface package built and AMENT_PREFIX_PATH set?)"
        ) from None
