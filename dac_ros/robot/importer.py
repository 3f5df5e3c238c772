"""A bag of a robot's own standard topics -> this project's demonstrations (`dac-bag import`, docs/robot.md,
"Demonstrations from a robot"). The bag is what `ros2 bag record` writes while a person teleoperates: the
JointState (and further sources) the robot YAML declares, the commands on /<controller>/commands, the reward topic,
and where declared the episode-end and e-stop topics.

Alignment, at the bridge's rate: ticks t_k = t_0 + (k + 1/2) / rate_hz, half a period after the first moment t_0
every source has sent (PHASE). At each tick the observation o_k is assembled as the bridge does (the same
`Assembler`, messages applied in stamp order: the header stamp, else the time the bag logged it); s_k is its stamp
(its oldest source's), or a period before t_k if that is later (no new message since: a gap). Step k is
(o_k, a_k, r_k, o_{k+1}): a_k the last command logged in (s_k, s_{k+1}], sent after o_k was taken and before o_{k+1}
was, else the one in effect at s_{k+1} (counted `held`); r_k the latest reward at
t_{k+1} (the bridge's rule, or the YAML's reward function); the end as the bridge decides it (end topic in the
step, or the termination function), plus the time limit; the delayed reward of the run applied per episode
(dac_ros.envs.DelayedReward). Each transition's header is stamped t_k, on the clock of the bag's stamps.

Dropped, with the reason counted: a tick whose observation is older than max_age (stale), steps before the first
command, steps after an episode's end until the robot is up again (its reset), steps during an e-stop, and the
last tick. A trajectory cut by a dropped step ends there, truncated, and the next begins at step 0."""

from __future__ import annotations

import os
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dac_ros.robot.assembly import Assembler
from dac_ros.robot.bridge import RewardDelay
from dac_ros.robot.config import RobotConfig
from dac_ros.types import Header, Transition, stamp_ns

JOINT_STATE = "sensor_msgs/msg/JointState"
SOURCE_TYPES = {
    "joint_state": JOINT_STATE,
    "float64_array": "std_msgs/msg/Float64MultiArray",
    "pose": "geometry_msgs/msg/PoseStamped",
    "twist": "geometry_msgs/msg/TwistStamped",
    "imu": "sensor_msgs/msg/Imu",
}
DEMO_ACTOR = "robot_demo"
PHASE = 0.5
"""The ticks lie this many periods after the observations of a robot that publishes at the bridge's rate: a
JointState up to half a period late (a loaded robot's timer) still belongs to its own tick, and a reward or an end
flag published just after it (no header: stamped when logged) still to its step. With ticks on the stamps
themselves, every late JointState fell to the next tick, pairing the observation before it with its command."""


class RobotBagError(ValueError):
    """The bag cannot give demonstrations for this config: one line naming the topic and what is wrong."""


@dataclass
class ImportReport:
    ticks: int = 0
    transitions: int = 0
    episodes: int = 0
    held: int = 0
    cut: int = 0
    """Trajectories cut short by a dropped step (their last step marked truncated)."""
    """Steps whose command is the one in effect from before the step (none logged in it)."""
    dropped: Counter = field(default_factory=Counter)
    returns: list[float] = field(default_factory=list)
    stamps: tuple[float, float] | None = None
    """The first and last transition's stamp (s), None for no transition."""

    def lines(self) -> list[str]:
        out = [
            f"{self.ticks} ticks at the bridge's rate -> {self.transitions} transitions in {self.episodes} "
            f"trajectories"
            + (
                f" (true return {np.mean(self.returns):.1f} mean, {min(self.returns):.1f} .. {max(self.returns):.1f})"
                if self.returns
                else ""
            )
        ]
        out.append(
            f"commands: {self.transitions - self.held} logged within their step, {self.held} held from before; "
            f"{self.cut} trajectories cut short by a dropped step (their last step truncated)"
        )
        if self.stamps is not None:
            first, last = self.stamps
            out.append(f"stamps: {first:.9f} .. {last:.9f} ({last - first:.3f} s of the bag's clock)")
        if self.dropped:
            out.append("dropped: " + ", ".join(f"{n} {why}" for why, n in self.dropped.most_common()))
        else:
            out.append("dropped: nothing")
        return out


def _stamp(msg, log_time_ns: int) -> float:
    header = getattr(msg, "header", None)
    if header is not None:
        s = header.stamp.sec + header.stamp.nanosec * 1e-9
        if s > 0:
            return s
    return log_time_ns * 1e-9


def _values(kind: str, msg) -> list[float]:
    if kind == "float64_array":
        return list(msg.data)
    if kind == "pose":
        p, q = msg.pose.position, msg.pose.orientation
        return [p.x, p.y, p.z, q.x, q.y, q.z, q.w]
    if kind == "twist":
        a, b = msg.twist.linear, msg.twist.angular
        return [a.x, a.y, a.z, b.x, b.y, b.z]
    q, w, a = msg.orientation, msg.angular_velocity, msg.linear_acceleration
    return [q.x, q.y, q.z, q.w, w.x, w.y, w.z, a.x, a.y, a.z]


def import_robot_bag(
    bag: str | os.PathLike, cfg: RobotConfig, reward_delay: int = 10
) -> tuple[list[Transition], ImportReport]:
    """The demonstration transitions of `bag` under `cfg`, and what was kept and dropped. BagError for an
    unreadable bag; RobotBagError for a declared topic the bag lacks or has with another type."""
    from dac_ros.bags import bag_info, read_messages
    from dac_ros.robot.assembly import BridgeInputError

    if cfg.action.interface != "forward_command":
        raise RobotBagError(
            f"action.interface {cfg.action.interface}: the import reads forward commands "
            "(std_msgs/Float64MultiArray) only"
        )
    wanted = {s.topic: SOURCE_TYPES[s.type] for s in cfg.observation.sources}
    wanted[cfg.action.topic] = "std_msgs/msg/Float64MultiArray"
    if cfg.reward.topic:
        wanted[cfg.reward.topic] = "std_msgs/msg/Float64"
    optional = {}
    if cfg.episode.end_topic:
        wanted[cfg.episode.end_topic] = "std_msgs/msg/Bool"
    if cfg.safety.estop_topic:
        optional[cfg.safety.estop_topic] = "std_msgs/msg/Bool"
    have = {t["name"]: t["type"] for t in bag_info(bag)["topics"]}
    for topic, type_name in {**wanted, **optional}.items():
        if topic not in have:
            if topic in optional:
                continue
            raise RobotBagError(
                f"{bag}: no topic {topic} (the robot config reads {type_name} there; the bag has "
                f"{', '.join(sorted(have)) or 'none'})"
            )
        if have[topic] != type_name:
            raise RobotBagError(f"{bag}: topic {topic} is {have[topic]}; the robot config reads {type_name} there")
    kinds = cfg.observation.topics
    events: list[tuple[float, int, str, Any]] = []  # (stamp, order, topic, payload)
    for m in read_messages(bag, topics=[t for t in {**wanted, **optional} if t in have]):
        events.append((_stamp(m.message, m.log_time_ns), len(events), m.topic, m.message))
    events.sort(key=lambda e: (e[0], e[1]))
    if not events:
        raise RobotBagError(f"{bag}: none of the declared topics has a message")

    assembler = Assembler(cfg.observation)
    period = cfg.period
    report = ImportReport()
    commands: list[tuple[float, np.ndarray]] = []
    rewards: list[tuple[float, float]] = []
    ends: list[tuple[float, bool]] = []
    estop: list[tuple[float, bool]] = []
    obs_at: list[tuple[float, np.ndarray | None, str, float]] = []  # per tick: (t, obs or None, why not, w)

    last_obs = max(e[0] for e in events if e[2] in kinds) if any(e[2] in kinds for e in events) else 0.0
    i, t = 0, None
    first_all = 0.0  # when every source has sent: the first tick (set with t, the first tick's time)
    while i < len(events) or t is not None:
        # the next tick: once every source has sent
        if t is not None and t > last_obs + PHASE * period + 1e-9:
            break  # no tick past the last observation message's own
        if t is not None and (i >= len(events) or events[i][0] > t):
            a = assembler.assemble()
            if a.obs is None:
                obs_at.append((t, None, "a source sent nothing yet", 0.0))
            elif t - a.stamp > cfg.observation.max_age:
                obs_at.append(
                    (t, None, f"stale (observation older than max_age {cfg.observation.max_age:g} s)", a.stamp)
                )
            else:
                obs_at.append((t, a.obs, "", max(a.stamp, t - period)))
            t = first_all + (len(obs_at) + 0.5) * period  # by index: no drift from summing the period
            if i >= len(events):
                break
            continue
        stamp, _, topic, msg = events[i]
        i += 1
        try:
            if topic in kinds:
                if kinds[topic] == "joint_state":
                    assembler.joint_state(topic, list(msg.name), msg.position, msg.velocity, msg.effort, stamp, stamp)
                else:
                    assembler.source(topic, _values(kinds[topic], msg), stamp, stamp)
        except BridgeInputError as e:
            raise RobotBagError(f"{bag}: {e}") from None
        if topic == cfg.action.topic:
            data = np.asarray(msg.data, np.float64)
            if data.shape == (len(cfg.action.joints),) and np.isfinite(data).all():
                commands.append((stamp, np.clip(data, cfg.action.lower, cfg.action.upper)))
            else:
                report.dropped["commands of another size or non-finite (ignored)"] += 1
        if topic == cfg.reward.topic:
            rewards.append((stamp, float(msg.data)))
        if topic == cfg.episode.end_topic:
            ends.append((stamp, bool(msg.data)))
        if topic == cfg.safety.estop_topic:
            estop.append((stamp, bool(msg.data)))
        if t is None and assembler.assemble().obs is not None:
            first_all = stamp
            t = stamp + 0.5 * period  # half a period after it: see PHASE
    report.ticks = len(obs_at)

    def latest(series, at: float, after: float | None = None):
        """The last value logged at or before `at` (and after `after`, if given); None if none."""
        import bisect

        k = bisect.bisect_right([s for s, _ in series], at) - 1
        if k < 0 or (after is not None and series[k][0] <= after):
            return None
        return series[k][1]

    transitions: list[Transition] = []
    delay = RewardDelay(cfg.reward.delay or reward_delay)
    episode, step, ret = 0, 0, 0.0
    after_end = False

    def cut() -> None:
        nonlocal episode, step, ret
        if step > 0:
            last = transitions[-1]
            if not (last.terminated or last.truncated):
                last.truncated = True  # as the delayed reward pays a partial window at a truncation
                last.reward += delay.unpaid()
                report.cut += 1
            report.returns.append(ret)
            episode += 1
        step, ret = 0, 0.0
        delay.reset()

    for k in range(len(obs_at) - 1):
        t0, obs, why, w0 = obs_at[k]
        t1, next_obs, why1, w1 = obs_at[k + 1]
        if obs is None or next_obs is None:
            report.dropped[why or why1] += 1
            cut()
            continue
        if estop and latest(estop, t1):
            report.dropped["during an e-stop"] += 1
            cut()
            continue
        command = latest(commands, w1, after=w0)  # sent after o_k was taken, before o_{k+1} was
        held = command is None
        if held:
            command = latest(commands, w1)
        if command is None:
            report.dropped["before the first command"] += 1
            continue
        if cfg.episode.termination is not None:
            terminated = bool(cfg.episode.termination(next_obs))
            up = not bool(cfg.episode.termination(obs))
        else:
            terminated = bool(cfg.episode.end_topic) and bool(latest(ends, t1, after=t0))
            up = not (bool(cfg.episode.end_topic) and bool(latest(ends, t0)))
        if after_end:
            if not up or terminated:
                report.dropped["after an episode's end, before the robot was up again (its reset)"] += 1
                continue
            after_end = False
        action = command.astype(np.float32)
        if cfg.reward.function is not None:
            r = float(cfg.reward.function(obs, action, next_obs))
        else:
            r = latest(rewards, t1)
            r = 0.0 if r is None else float(r)
        truncated = not terminated and step + 1 >= cfg.episode.max_steps
        paid = delay.step(r, terminated, truncated)
        transitions.append(
            Transition(
                len(transitions),
                DEMO_ACTOR,
                episode,
                step,
                0,
                cfg.task,
                obs,
                action,
                paid,
                r,
                next_obs,
                terminated,
                truncated,
                Header(stamp_ns(t0)),
            )
        )
        report.held += int(held)
        step += 1
        ret += r
        if terminated or truncated:
            report.returns.append(ret)
            episode, step, ret = episode + 1, 0, 0.0
            delay.reset()
            after_end = terminated
    if obs_at:
        report.dropped["the last tick (no next observation)"] += 1
    cut()
    report.transitions = len(transitions)
    if transitions:
        report.stamps = (transitions[0].header.stamp_ns * 1e-9, transitions[-1].header.stamp_ns * 1e-9)
    report.episodes = len(report.returns)
    return transitions, report
