"""Offered QoS profiles in the rosbag2 version 9 form (metadata.yaml and the MCAP channel metadata)."""

from __future__ import annotations

from typing import Any

import yaml

from dac_ros.bags.errors import BagMetadataError

INFINITE_DURATION = {"sec": 9223372036, "nsec": 854775807}
"""RMW_DURATION_INFINITE as rosbag2 writes it."""

_QOS_NAMES = {  # rosbag2 < 9 wrote the rmw enum values; version 9 writes these names
    "history": ["system_default", "keep_last", "keep_all", "unknown"],
    "reliability": ["system_default", "reliable", "best_effort", "unknown", "best_available"],
    "durability": ["system_default", "transient_local", "volatile", "unknown", "best_available"],
    "liveliness": ["system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown", "best_available"],
}


def qos_profile(
    history: str = "keep_last",
    depth: int = 10,
    reliability: str = "reliable",
    durability: str = "volatile",
    liveliness: str = "automatic",
) -> dict:
    """One offered QoS profile as rosbag2 v9 serialises it (infinite deadline, lifespan and lease)."""
    return {
        "history": history,
        "depth": int(depth),
        "reliability": reliability,
        "durability": durability,
        "deadline": dict(INFINITE_DURATION),
        "lifespan": dict(INFINITE_DURATION),
        "liveliness": liveliness,
        "liveliness_lease_duration": dict(INFINITE_DURATION),
        "avoid_ros_namespace_conventions": False,
    }


def demo_qos(depth: int) -> dict:
    """What `dac-bag play` offers on a topic of `depth` messages (dac_ros.ros.bag_io.player_qos): reliable +
    transient_local + keep_last(depth), so a learner that joins late still receives every transition."""
    return qos_profile("keep_last", max(1, int(depth)), "reliable", "transient_local")


def dump_qos_profiles(profiles: list[dict]) -> str:
    """The YAML string rosbag2 stores in the MCAP channel metadata `offered_qos_profiles`."""
    return yaml.safe_dump(profiles, default_flow_style=False, sort_keys=False).strip() if profiles else ""


def parse_qos_profiles(value: Any, where: str = "offered_qos_profiles") -> list[dict]:
    """Offered QoS profiles from metadata.yaml or channel metadata: a YAML string (rosbag2 <= 8 and the
    channel metadata) or a list (metadata.yaml v9); enum values (v8) become their v9 names."""
    if value in (None, ""):
        return []
    if isinstance(value, str):
        try:
            value = yaml.safe_load(value)
        except yaml.YAMLError as e:
            raise BagMetadataError(f"{where}: not YAML ({e})") from None
    if not isinstance(value, list):
        raise BagMetadataError(f"{where}: expected a list of QoS profiles, got {type(value).__name__}")
    out = []
    for p in value:
        if not isinstance(p, dict):
            raise BagMetadataError(f"{where}: a QoS profile is {type(p).__name__}, not a mapping")
        p = dict(p)
        for key, names in _QOS_NAMES.items():
            v = p.get(key)
            if isinstance(v, int) and not isinstance(v, bool):
                p[key] = names[v] if 0 <= v < len(names) else "unknown"
        out.append(p)
    return out
