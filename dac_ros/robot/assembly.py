"""The observation from the robot's latest messages, in the YAML's order (docs/robot.md, "Observations").

Each message arrives as plain values (`dac_ros/ros/robot_io.py` converts the ROS messages): a JointState as its
names and position/velocity/effort arrays, every other source as its list of values (PoseStamped: position xyz,
orientation xyzw; TwistStamped: linear xyz, angular xyz; Imu: orientation xyzw, angular velocity xyz, linear
acceleration xyz; Float64MultiArray: its data). Each carries its stamp: the header's, or the time it was received
where there is none (Float64MultiArray) or it is zero. The observation's age is that of its oldest part."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dac_ros.robot.config import ObservationConfig, Source


class BridgeInputError(ValueError):
    """A message the declared observation cannot use (an unknown joint name, a wrong size): one line naming it."""


@dataclass
class _JointState:
    index: dict[str, int]
    arrays: dict[str, np.ndarray]
    stamp: float


@dataclass
class _Values:
    values: np.ndarray
    stamp: float


@dataclass(frozen=True)
class Assembled:
    obs: np.ndarray | None
    """float32, the declared order; None when a source has sent nothing yet."""
    stamp: float = 0.0
    """The oldest part's stamp (seconds)."""
    missing: str = ""
    """The first source that has sent nothing yet."""

    def age(self, now: float) -> float:
        return now - self.stamp


def _where(i: int, s: Source) -> str:
    return f"observation.sources[{i}] ({s.type} {s.topic})"


class Assembler:
    """The latest message of each declared topic, and the observation assembled from them."""

    def __init__(self, cfg: ObservationConfig):
        self.cfg = cfg
        self.joint_states: dict[str, _JointState] = {}
        self.values: dict[str, _Values] = {}
        self.by_topic: dict[str, list[tuple[int, Source]]] = {}
        for i, s in enumerate(cfg.sources):
            self.by_topic.setdefault(s.topic, []).append((i, s))

    @staticmethod
    def stamp_of(stamp: float, received: float) -> float:
        return stamp if stamp > 0 else received

    def joint_state(
        self, topic: str, names: list[str], position, velocity, effort, stamp: float, received: float
    ) -> None:
        """A sensor_msgs/JointState on `topic`; BridgeInputError when a declared joint or field is not in it."""
        index = {n: k for k, n in enumerate(names)}
        arrays = {
            "position": np.asarray(position, np.float64),
            "velocity": np.asarray(velocity, np.float64),
            "effort": np.asarray(effort, np.float64),
        }
        for i, s in self.by_topic.get(topic, []):
            unknown = [j for j in s.joints if j not in index]
            if unknown:
                raise BridgeInputError(
                    f"{_where(i, s)}: joint {unknown[0]!r} is not in the JointState (its joints: "
                    f"{', '.join(names) or 'none'})"
                )
            arr = arrays[s.field]
            if len(arr) != len(names):
                raise BridgeInputError(
                    f"{_where(i, s)}: the JointState has {len(names)} names and {len(arr)} {s.field} values"
                )
        self.joint_states[topic] = _JointState(index, arrays, self.stamp_of(stamp, received))

    def source(self, topic: str, values, stamp: float, received: float) -> None:
        """Any other source's values on `topic`; BridgeInputError for a wrong number of values."""
        arr = np.asarray(values, np.float64).reshape(-1)
        for i, s in self.by_topic.get(topic, []):
            if arr.size != s.size:
                raise BridgeInputError(f"{_where(i, s)}: {arr.size} values, declared {s.size}")
        self.values[topic] = _Values(arr, self.stamp_of(stamp, received))

    def assemble(self) -> Assembled:
        parts, stamps = [], []
        for s in self.cfg.sources:
            if s.type == "joint_state":
                js = self.joint_states.get(s.topic)
                if js is None:
                    return Assembled(None, missing=f"{s.topic} (JointState)")
                part = js.arrays[s.field][[js.index[j] for j in s.joints]]
                stamps.append(js.stamp)
            else:
                v = self.values.get(s.topic)
                if v is None:
                    return Assembled(None, missing=f"{s.topic} ({s.type})")
                part = v.values
                stamps.append(v.stamp)
            if s.clip is not None:
                part = np.clip(part, *s.clip)
            parts.append(part)
        return Assembled(np.concatenate(parts).astype(np.float32), min(stamps))
