"""The robot bridge's ROS side (docs/robot.md): the standard messages a robot speaks <-> the plain values of
`dac_ros.robot`, the subscriptions and publishers its YAML declares, and the check that each declared topic carries
the type the YAML reads. The only module of the bridge that imports rclpy (with sim_node/robot_bridge.py)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from builtin_interfaces.msg import Duration as DurationMsg
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from rclpy.task import Future
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool, Float64, Float64MultiArray
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from dac_ros.robot.config import ActionConfig, RobotConfig

SOURCE_MSGS = {
    "joint_state": JointState,
    "float64_array": Float64MultiArray,
    "pose": PoseStamped,
    "twist": TwistStamped,
    "imu": Imu,
}
RELIABLE = QoSProfile(depth=10)
"""Commands, the e-stop: reliable, volatile (what ros2_control's controllers and `ros2 topic pub` use)."""
SENSOR_QOS = qos_profile_sensor_data
"""Observations, reward and episode ends: best effort, which hears reliable and best-effort publishers alike."""


def type_name(cls) -> str:
    """'sensor_msgs/msg/JointState'."""
    module = cls.__module__.split(".")
    return f"{module[0]}/{module[1]}/{cls.__name__}"


def stamp_seconds(header) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def source_values(kind: str, msg) -> tuple[list[float], float]:
    """(values, stamp in seconds; 0 for none) of a non-JointState source message."""
    if kind == "float64_array":
        return list(msg.data), 0.0
    if kind == "pose":
        p, q = msg.pose.position, msg.pose.orientation
        return [p.x, p.y, p.z, q.x, q.y, q.z, q.w], stamp_seconds(msg.header)
    if kind == "twist":
        lin, ang = msg.twist.linear, msg.twist.angular
        return [lin.x, lin.y, lin.z, ang.x, ang.y, ang.z], stamp_seconds(msg.header)
    if kind == "imu":
        q, w, a = msg.orientation, msg.angular_velocity, msg.linear_acceleration
        return [q.x, q.y, q.z, q.w, w.x, w.y, w.z, a.x, a.y, a.z], stamp_seconds(msg.header)
    raise ValueError(f"unknown source type {kind!r}")


def command_msg(cfg: ActionConfig, values: np.ndarray, period: float):
    """The command as the controller takes it: Float64MultiArray (forward command controller) or a one-point
    JointTrajectory reached in one control period."""
    data = [float(v) for v in values]
    if cfg.interface == "forward_command":
        return Float64MultiArray(data=data)
    nanos = int(round(period * 1e9))
    point = JointTrajectoryPoint(positions=data, time_from_start=DurationMsg(sec=nanos // 10**9, nanosec=nanos % 10**9))
    return JointTrajectory(joint_names=list(cfg.joints), points=[point])


def command_type(cfg: ActionConfig):
    return Float64MultiArray if cfg.interface == "forward_command" else JointTrajectory


def expected_types(cfg: RobotConfig) -> dict[str, tuple[str, str, bool]]:
    """topic -> (the type the YAML reads or writes there, the field that declares it, the bridge reads it)."""
    out: dict[str, tuple[str, str, bool]] = {}
    for i, s in enumerate(cfg.observation.sources):
        out.setdefault(s.topic, (type_name(SOURCE_MSGS[s.type]), f"observation.sources[{i}]", True))
    if cfg.reward.topic:
        out[cfg.reward.topic] = (type_name(Float64), "reward.topic", True)
    if cfg.episode.end_topic:
        out[cfg.episode.end_topic] = (type_name(Bool), "episode.end_topic", True)
    if cfg.safety.estop_topic:
        out[cfg.safety.estop_topic] = (type_name(Bool), "safety.estop_topic", True)
    out[cfg.action.topic] = (type_name(command_type(cfg.action)), "action.controller", False)
    return out


def type_problem(node: Node, cfg: RobotConfig) -> str:
    """'' or the first declared topic on which another node publishes (an input) or subscribes (the commands)
    another message type: one line naming it."""
    me = (node.get_name(), node.get_namespace())
    for topic, (wanted, where, reads) in expected_types(cfg).items():
        peers = node.get_publishers_info_by_topic(topic) if reads else node.get_subscriptions_info_by_topic(topic)
        found = sorted({p.topic_type for p in peers if (p.node_name, p.node_namespace) != me} - {wanted})
        if found:
            role = "publishes" if reads else "reads"
            return f"{where}: {topic}: a node {role} {found[0]} there; the robot config expects {wanted}"
    if cfg.episode.reset_service:
        services = dict(node.get_service_names_and_types())
        types = services.get(cfg.episode.reset_service)
        if types and type_name(Trigger) not in types:
            return (
                f"episode.reset_service: service {cfg.episode.reset_service} is {', '.join(types)}; the robot "
                f"config expects {type_name(Trigger)}"
            )
    return ""


class RobotIO:
    """The bridge's subscriptions, command publisher and reset client. Every message goes to `handle(kind, topic,
    values...)`; a callback that raises is reported to `on_error(exception)`."""

    def __init__(
        self,
        node: Node,
        cfg: RobotConfig,
        bridge,
        on_error: Callable[[Exception], None],
        on_estop: Callable[[bool], None],
        on_reset: Callable[[bool, str], None],
        on_tick_topic: Callable[[], None] | None = None,
    ):
        self.node, self.cfg, self.bridge = node, cfg, bridge
        self.on_error, self.on_estop, self.on_reset = on_error, on_estop, on_reset
        self.subscriptions = []
        # The reward and the episode end first: a step's reward published just before its observation is then
        # handed over first where both wait in one spin (the executor takes ready subscriptions in this order).
        if cfg.reward.topic:
            self.subscriptions.append(
                node.create_subscription(
                    Float64, cfg.reward.topic, self.wrap(lambda m: bridge.on_reward(m.data)), SENSOR_QOS
                )
            )
        if cfg.episode.end_topic:
            self.subscriptions.append(
                node.create_subscription(
                    Bool, cfg.episode.end_topic, self.wrap(lambda m: bridge.on_end(m.data)), SENSOR_QOS
                )
            )
        for topic, kind in cfg.observation.topics.items():
            fn: Callable[[object], None]
            if kind == "joint_state":

                def on_joint_state(msg, t=topic):
                    bridge.on_joint_state(
                        t, msg.name, msg.position, msg.velocity, msg.effort, stamp_seconds(msg.header)
                    )

                fn = on_joint_state
            else:

                def on_source(msg, t=topic, k=kind):
                    values, stamp = source_values(k, msg)
                    bridge.on_source(t, values, stamp)

                fn = on_source

            if topic == cfg.tick_on and on_tick_topic is not None:
                fn = self.then(fn, on_tick_topic)
            self.subscriptions.append(node.create_subscription(SOURCE_MSGS[kind], topic, self.wrap(fn), SENSOR_QOS))
        if cfg.safety.estop_topic:

            def estop(msg: Bool) -> None:
                on_estop(bool(msg.data))

            self.subscriptions.append(node.create_subscription(Bool, cfg.safety.estop_topic, estop, RELIABLE))
        self.command_pub = node.create_publisher(command_type(cfg.action), cfg.action.topic, RELIABLE)
        self.reset_client = (
            node.create_client(Trigger, cfg.episode.reset_service) if cfg.episode.reset_service else None
        )
        self.reset_future: Future | None = None

    @staticmethod
    def then(fn: Callable[[object], None], after: Callable[[], None]) -> Callable[[object], None]:
        def both(msg) -> None:
            fn(msg)
            after()

        return both

    def wrap(self, fn):
        def callback(msg):
            try:
                fn(msg)
            except Exception as e:  # BridgeInputError: the node decides (fatal before the first step)
                self.on_error(e)

        return callback

    def command(self, values: np.ndarray) -> None:
        self.command_pub.publish(command_msg(self.cfg.action, values, self.cfg.period))

    def reset(self) -> None:
        """Ask the reset service (the answer goes to on_reset; the bridge's reset_timeout asks again)."""
        if self.reset_client is None:
            return
        if self.reset_future is not None and not self.reset_future.done():
            self.reset_future.cancel()
        if not self.reset_client.service_is_ready():
            return  # no server yet: the bridge asks again after reset_timeout
        self.reset_future = self.reset_client.call_async(Trigger.Request())
        self.reset_future.add_done_callback(self._reset_done)

    def _reset_done(self, future) -> None:
        if future.cancelled():
            return
        try:
            response = future.result()
        except Exception as e:
            self.on_reset(False, f"{type(e).__name__}: {e}")
            return
        self.on_reset(bool(response.success), response.message)
