"""Writing bags: `BagWriter` (incremental, used by the recorder) and `write_demonstration_bag`."""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from dac_ros.bags.cdr import encode_message, encode_transition
from dac_ros.bags.errors import EmptyBagError, WrongTaskError
from dac_ros.bags.layout import DEMO_TOPIC, METADATA_VERSION, ROS_DISTRO, TRANSITION_TYPE
from dac_ros.bags.qos import demo_qos, dump_qos_profiles
from dac_ros.bags.schema import message_definition, type_description_hash
from dac_ros.bags.validate import validate_transitions
from dac_ros.types import Transition


def _library() -> str:
    from importlib.metadata import version

    from dac_ros import __version__

    return f"dac_ros {__version__}; mcap {version('mcap')}; mcap-ros2-support {version('mcap-ros2-support')}"


def _custom_str(v: Any) -> str:
    return v if isinstance(v, str) else json.dumps(v)


@dataclass
class _TopicState:
    name: str
    type: str
    channel_id: int
    offered_qos: list[dict]
    type_hash: str
    definition: str
    count: int = 0


class BagWriter:
    """Writes one bag directory (metadata.yaml + <name>_0.mcap) incrementally: `add_topic`, `write` CDR bytes
    (or `write_message` a dict/object, encoded by mcap_ros2), `close`. Used by `write_demonstration_bag`
    and the recorder; `close` finalises the MCAP (summary, indexes) and writes metadata.yaml."""

    def __init__(
        self,
        path: str | os.PathLike,
        overwrite: bool = False,
        compression: str = "zstd",
        chunk_size: int = 4 * 1024 * 1024,
        name: str | None = None,
    ):
        self.path = Path(path)
        if self.path.exists():
            if not overwrite and (not self.path.is_dir() or any(self.path.iterdir())):
                raise FileExistsError(f"{self.path}: exists (choose another output or pass overwrite)")
            shutil.rmtree(self.path) if self.path.is_dir() else self.path.unlink()
        self.path.mkdir(parents=True)
        self.file_name = f"{name or self.path.name}_0.mcap"
        self._stream = open(self.path / self.file_name, "wb")
        kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        self._mcap = McapWriter(
            self._stream, chunk_size=chunk_size, compression=kind[compression], enable_crcs=True, enable_data_crcs=True
        )
        self._mcap.start(profile="ros2", library=_library())
        self._schemas: dict[str, tuple[int, str]] = {}
        self.topics: dict[str, _TopicState] = {}
        self.custom_data: dict[str, str] = {}
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self.closed = False

    def add_topic(
        self,
        topic: str,
        type_name: str,
        offered_qos: list[dict] | None = None,
        definition: str | None = None,
        type_hash: str | None = None,
    ) -> None:
        """Register `topic` of `type_name` (definition and RIHS01 type hash looked up when not given); a no-op
        when known."""
        if topic in self.topics:
            if self.topics[topic].type != type_name:
                raise ValueError(f"{topic} is already {self.topics[topic].type}, not {type_name}")
            return
        if type_name not in self._schemas:
            text = definition if definition is not None else message_definition(type_name)
            self._schemas[type_name] = (self._mcap.register_schema(type_name, "ros2msg", text.encode()), text)
        type_hash = type_description_hash(type_name) if type_hash is None else type_hash
        offered = list(offered_qos or [])
        schema_id, text = self._schemas[type_name]
        channel = self._mcap.register_channel(
            topic, "cdr", schema_id, {"offered_qos_profiles": dump_qos_profiles(offered), "topic_type_hash": type_hash}
        )
        self.topics[topic] = _TopicState(topic, type_name, channel, offered, type_hash, text)

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Append one serialized (CDR) message received or stamped at `log_time_ns`."""
        st = self.topics[topic]
        self._mcap.add_message(
            st.channel_id,
            log_time=log_time_ns,
            data=data,
            publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
            sequence=st.count,
        )
        st.count += 1
        self.start_ns = log_time_ns if self.start_ns is None else min(self.start_ns, log_time_ns)
        self.end_ns = log_time_ns if self.end_ns is None else max(self.end_ns, log_time_ns)

    def write_message(self, topic: str, message: Any, log_time_ns: int) -> None:
        """Encode `message` (a dict or object with the type's fields) with mcap_ros2 (`encode_message`, by the
        definition registered for the topic's type) and append it. For a few messages: `write` CDR bytes in bulk."""
        st = self.topics[topic]
        self.write(topic, encode_message(st.type, st.definition, message), log_time_ns)

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())

    def metadata(self) -> dict:
        """rosbag2_bagfile_information as rosbag2 (Jazzy, version 9) writes it."""
        start = self.start_ns or 0
        duration = (self.end_ns - start) if self.end_ns is not None else 0
        count = self.message_count
        return {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t.name,
                        "type": t.type,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": t.offered_qos,
                        "type_description_hash": t.type_hash,
                    },
                    "message_count": t.count,
                }
                for t in self.topics.values()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.file_name],
            "files": [
                {
                    "path": self.file_name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": count,
                }
            ],
            "custom_data": dict(self.custom_data) or None,
            "ros_distro": ROS_DISTRO,
        }

    def close(self) -> None:
        """Finalise: the `rosbag2` metadata record, the MCAP summary, then metadata.yaml (idempotent)."""
        if self.closed:
            return
        self.closed = True
        meta = self.metadata()
        self._mcap.add_metadata("rosbag2", {"serialized_metadata": yaml.safe_dump(meta, sort_keys=False)})
        self._mcap.finish()
        self._stream.close()
        text = yaml.safe_dump({"rosbag2_bagfile_information": meta}, sort_keys=False, default_flow_style=False)
        tmp = self.path / "metadata.yaml.tmp"
        tmp.write_text(text)
        tmp.replace(self.path / "metadata.yaml")

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_demonstration_bag(
    path: str | os.PathLike,
    transitions: list[Transition],
    metadata: dict | None = None,
    *,
    start_time_ns: int | None = None,
    step_period_ns: int = 1_000_000,
    overwrite: bool = False,
) -> Path:
    """Write `transitions` as dac_msgs/Transition on /dac/demonstrations into a new bag at `path`.

    The transitions are validated first (one task, consistent dims, finite values, unique seqs). Message
    i is stamped `start_time_ns + i * step_period_ns` (make_demo_bag passes the environment's dt, so the
    bag's duration is the simulated time of the demonstrations). `metadata` (task, expert_returns,
    expert_seed, commit, recorder, ...) goes into custom_data (non-strings as JSON) beside the summary
    keys added here: task, trajectories, transitions, obs_dim, act_dim, mean_return. The bag appears
    atomically (written beside `path`, then renamed)."""
    path = Path(path)
    if not transitions:
        raise EmptyBagError(f"{path}: no transitions to write")
    summary = validate_transitions(transitions, str(path))
    custom = {k: _custom_str(v) for k, v in (metadata or {}).items()}
    custom.setdefault("task", summary.task)
    custom.update(
        trajectories=str(len(summary.complete)),
        transitions=str(len(transitions)),
        obs_dim=str(summary.obs_dim),
        act_dim=str(summary.act_dim),
        mean_return=repr(summary.mean_return),
    )
    if custom["task"] != summary.task:
        raise WrongTaskError(f"{path}: metadata task {custom['task']!r} but the transitions are {summary.task!r}")
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: exists (choose another output or pass overwrite)")
    tmp = path.with_name(path.name + ".writing")
    if tmp.exists():
        shutil.rmtree(tmp)
    start = time.time_ns() if start_time_ns is None else int(start_time_ns)
    with BagWriter(tmp, name=path.name) as w:
        w.custom_data = custom
        w.add_topic(DEMO_TOPIC, TRANSITION_TYPE, [demo_qos(len(transitions))])
        for i, t in enumerate(transitions):
            w.write(DEMO_TOPIC, encode_transition(t), start + i * int(step_period_ns))
    if path.exists():
        shutil.rmtree(path)
    tmp.rename(path)
    return path
