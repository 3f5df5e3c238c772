"""`bag_info` and `format_info`: what `dac-bag info` reports, a bag's summary with its demonstrations'
trajectories, returns and the Table 1 reference."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from dac_ros.bags.layout import DEMO_TOPIC, TRANSITION_TYPE
from dac_ros.bags.reader import _decoded, _iter_raw, _open, _require_messages
from dac_ros.bags.schema import transition_has_header
from dac_ros.bags.transitions import _transition_topic, _transitions
from dac_ros.bags.validate import validate_transitions


def table1_reference(task: str) -> float | None:
    """Table 1 demonstration quality of `task` (None for tasks outside the table)."""
    from dac_ros.config import task_spec

    try:
        return task_spec(task).demo_quality
    except ValueError:
        return None


def bag_info(path: str | os.PathLike) -> dict:
    """What `dac-bag info` prints: files, size, duration, topics (type, count, QoS), custom metadata, and for
    a bag with dac_msgs/Transition messages the trajectories with their returns, the mean and the
    Table 1 reference. Raises the BagError of a bad bag (demonstrations are fully validated)."""
    bag = _open(path)
    _require_messages(bag)
    meta = bag.metadata
    topics = [bag.topic(c) for c in bag.channels.values()]
    st = bag.statistics
    start = st.message_start_time if st else int(meta.get("starting_time", {}).get("nanoseconds_since_epoch", 0))
    end = st.message_end_time if st else start + int(meta.get("duration", {}).get("nanoseconds", 0))
    info: dict[str, Any] = {
        "path": str(bag.path),
        "mcap": str(bag.mcap_path),
        "size_bytes": bag.mcap_path.stat().st_size,
        "has_metadata_yaml": bag.has_metadata_yaml,
        "metadata_version": meta.get("version"),
        "storage_identifier": meta.get("storage_identifier", "mcap"),
        "ros_distro": meta.get("ros_distro", ""),
        "library": bag.library,
        "chunk_compression": bag.chunk_compression,
        "start_ns": start,
        "end_ns": end,
        "duration_ns": end - start,
        "message_count": st.message_count if st else int(meta.get("message_count", 0)),
        "topics": [t.__dict__ for t in topics],
        "custom_data": dict(meta.get("custom_data") or {}),
    }
    has_demos = any(t.type == TRANSITION_TYPE or t.name == DEMO_TOPIC for t in topics)
    if has_demos:
        transitions = _transitions(bag, validate=False)
        s = validate_transitions(transitions, str(bag.mcap_path))
        ch, schema = _transition_topic(bag)
        ref = table1_reference(s.task)
        stamps = [t.header.stamp_ns for t in transitions]
        mean = s.mean_return
        info["demonstrations"] = {
            "topic": ch.topic,
            "task": s.task,
            "obs_dim": s.obs_dim,
            "act_dim": s.act_dim,
            "transitions": len(transitions),
            "trajectories": [{k: v for k, v in tr.__dict__.items() if k != "indices"} for tr in s.trajectories],
            "complete_trajectories": len(s.complete),
            "mean_return": mean,
            "std_return": float(np.std(s.returns)) if s.returns else float("nan"),
            "table1_reference": ref,
            "difference_pct": (100.0 * (mean - ref) / abs(ref)) if ref and s.returns else None,
            "header": transition_has_header(schema.data.decode(errors="replace"), schema.encoding),
            "stamp_first_ns": min(stamps),
            "stamp_last_ns": max(stamps),
            "stamped": sum(1 for x in stamps if x),
            "frame_ids": sorted({t.header.frame_id for t in transitions}),
        }
    others = {t.name for t in topics if t.type != TRANSITION_TYPE}
    if others:  # decode every other message once (mcap_ros2), so an undecodable bag fails here as well
        for _ in _decoded(bag, others):
            pass
    elif not has_demos:
        for _ in _iter_raw(bag, None):
            pass
    return info


def format_info(info: dict) -> str:
    """`info` as the text `dac-bag info` prints (ros2 bag info's layout, plus the demonstrations)."""

    def ts(ns: int) -> str:
        clock = time.strftime("%b %d %Y %H:%M:%S", time.gmtime(ns / 1e9))
        return f"{clock}.{ns % 10**9:09d} UTC ({ns // 10**9}.{ns % 10**9:09d})"

    lines = [
        f"Files:             {Path(info['mcap']).name}",
        f"Bag size:          {info['size_bytes'] / 2**20:.2f} MiB",
        f"Storage id:        {info['storage_identifier']} (rosbag2 metadata version {info['metadata_version']}"
        f"{'' if info['has_metadata_yaml'] else ', no metadata.yaml'})",
        f"ROS Distro:        {info['ros_distro'] or '-'}",
        f"Chunk compression: {', '.join(info['chunk_compression']) or '-'}",
        f"Duration:          {info['duration_ns'] // 10**9}.{info['duration_ns'] % 10**9:09d}s",
        f"Start:             {ts(info['start_ns'])}",
        f"End:               {ts(info['end_ns'])}",
        f"Messages:          {info['message_count']}",
    ]
    for i, t in enumerate(info["topics"]):
        lines.append(
            f"{'Topic information: ' if i == 0 else ' ' * 19}Topic: {t['name']} | Type: {t['type']} | "
            f"Count: {t['count']} | Serialization Format: {t['serialization_format']}"
        )
    if info["custom_data"]:
        lines.append("Custom data:")
        lines += [f"  {k}: {v}" for k, v in info["custom_data"].items()]
    d = info.get("demonstrations")
    if d:
        lines.append(
            f"Demonstrations:    {d['topic']}: {d['task']}, obs {d['obs_dim']} / action {d['act_dim']}, "
            f"{d['transitions']} transitions, {d['complete_trajectories']} complete trajectories"
        )
        if not d["header"]:
            lines.append("  Stamps:          none (recorded before dac_msgs/Transition carried a std_msgs/Header)")
        else:
            first, last = d["stamp_first_ns"], d["stamp_last_ns"]
            frames = ", ".join(repr(f) for f in d["frame_ids"])
            lines.append(
                f"  Stamps:          {first // 10**9}.{first % 10**9:09d} .. {last // 10**9}.{last % 10**9:09d} "
                f"({(last - first) / 1e9:.3f} s; {d['stamped']} of {d['transitions']} stamped; frame_id {frames})"
            )
        lines.append(f"  {'#':>3} {'actor':<10} {'episode':>7} {'steps':>6} {'return':>11} {'delayed':>11}  end")
        for k, tr in enumerate(d["trajectories"]):
            lines.append(
                f"  {k:>3} {tr['actor_id'][:10]:<10} {tr['episode_id']:>7} {tr['length']:>6} "
                f"{tr['true_return']:>11.2f} {tr['delayed_return']:>11.2f}  {tr['end']}"
            )
        ref = d["table1_reference"]
        diff = d["difference_pct"]
        lines.append(
            f"  mean return {d['mean_return']:.2f} (std {d['std_return']:.2f}) over "
            f"{d['complete_trajectories']} complete trajectories; Table 1 reference "
            f"{'-' if ref is None else f'{ref:.1f}'}"
            f"{'' if diff is None else f' ({diff:+.1f}%)'}"
        )
    return "\n".join(lines)
