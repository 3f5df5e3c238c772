"""The stand-in robot: a MuJoCo task that speaks only standard messages, as ros2_control's mock hardware does
(docs/robot.md, "The stand-in robot"). For tests, and for trying the robot path without a robot.

On a wall-clock timer at `rate_hz` it steps the task's environment once (its own simulated dt) with the latest
command and publishes, in this order:
    <prefix>/reward               std_msgs/Float64, the task's reward for that step
    <prefix>/terminated           std_msgs/Bool, the task's termination (the robot fell)
    /joint_states                 sensor_msgs/JointState (every 1-dof joint: position, velocity, actuator effort)
It takes:
    /<controller>/commands        std_msgs/Float64MultiArray, one value per actuator (a forward command controller)
    <prefix>/reset                std_srvs/Trigger: the task's reset (a new initial state), then a JointState at once

Usage (after `bash scripts/setup.sh && source scripts/env.sh`):
    ros2 run sim_node standin_robot --ros-args -p task:=InvertedPendulum-v5 -p rate_hz:=50.0
"""

from __future__ import annotations

import signal
import sys
from typing import Any

import numpy as np

CONTROLLER = "effort_controller"
PREFIX = "/standin"


def main(args: list[str] | None = None) -> int:
    import gymnasium as gym
    import mujoco
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool, Float64, Float64MultiArray
    from std_srvs.srv import Trigger

    from dac_ros.ros.node_main import ros_environment

    class StandinRobot(Node):
        def __init__(self):
            super().__init__("standin_robot")
            self.task = self.declare_parameter("task", "InvertedPendulum-v5").value
            self.rate_hz = float(self.declare_parameter("rate_hz", 50.0).value)
            self.seed = int(self.declare_parameter("seed", 0).value)
            controller = self.declare_parameter("controller", CONTROLLER).value
            prefix = self.declare_parameter("prefix", PREFIX).value.rstrip("/")
            joint_states = self.declare_parameter("joint_states", "/joint_states").value
            env: Any = gym.make(self.task).unwrapped  # a MuJoCo env: model, data, dt
            self.env = env
            model = env.model
            one_dof = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
            self.joints = [
                (model.joint(j).name, int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j]))
                for j in range(model.njnt)
                if int(model.jnt_type[j]) in one_dof
            ]
            self.act_dim = int(np.prod(env.action_space.shape))
            self.command = np.zeros(self.act_dim)
            self.bad_commands = 0
            self.resets = 0
            self.steps = 0
            self.env.reset(seed=self.seed)
            qos = QoSProfile(depth=10)
            self.js_pub = self.create_publisher(JointState, joint_states, qos)
            self.reward_pub = self.create_publisher(Float64, f"{prefix}/reward", qos)
            self.term_pub = self.create_publisher(Bool, f"{prefix}/terminated", qos)
            self.create_subscription(Float64MultiArray, f"/{controller.strip('/')}/commands", self.on_command, qos)
            self.create_service(Trigger, f"{prefix}/reset", self.on_reset)
            self.create_timer(1.0 / self.rate_hz, self.on_tick)
            self.get_logger().info(
                f"stand-in robot {self.task}: {self.rate_hz:g} Hz ({env.dt:g} s simulated per "
                f"step), joints {', '.join(n for n, _, _ in self.joints)}, commands on "
                f"/{controller.strip('/')}/commands ({self.act_dim})"
            )

        def on_command(self, msg: Float64MultiArray) -> None:
            data = np.asarray(msg.data, np.float64)
            if data.shape != (self.act_dim,) or not np.isfinite(data).all():
                self.bad_commands += 1
                if self.bad_commands <= 10:
                    self.get_logger().warning(
                        f"command with {data.size} values (or non-finite ones) ignored; {self.act_dim} expected"
                    )
                return
            self.command = data

        def publish_state(self, reward: float | None, terminated: bool) -> None:
            d = self.env.data
            msg = JointState()
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.name = [n for n, _, _ in self.joints]
            msg.position = [float(d.qpos[q]) for _, q, _ in self.joints]
            msg.velocity = [float(d.qvel[v]) for _, _, v in self.joints]
            msg.effort = [float(d.qfrc_actuator[v]) for _, _, v in self.joints]
            if reward is not None:  # the reward and the end first: a bridge stepping on JointState has them then
                self.reward_pub.publish(Float64(data=float(reward)))
            self.term_pub.publish(Bool(data=bool(terminated)))
            self.js_pub.publish(msg)

        def on_tick(self) -> None:
            _, reward, terminated, _, _ = self.env.step(self.command.astype(np.float32))
            self.steps += 1
            self.publish_state(float(reward), bool(terminated))

        def on_reset(self, request, response):
            self.resets += 1
            self.env.reset(seed=self.seed + self.resets)
            self.command = np.zeros(self.act_dim)
            self.publish_state(None, False)
            response.success, response.message = True, f"reset {self.resets}"
            return response

    ros_environment()
    # this process's own SIGINT/SIGTERM handling: rclpy's shuts the context down under the executor, which
    # then raised RCLError ("the given context is not valid") while building its wait set: exit code 1
    # on a requested stop (seen in a test of `dac-launch robot:=`)
    from rclpy.signals import SignalHandlerOptions

    stop: list[int] = []
    previous = {s: signal.signal(s, lambda n, _f: stop.append(n)) for s in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(args=sys.argv if args is None else args, signal_handler_options=SignalHandlerOptions.NO)
    node = StandinRobot()
    executor = SingleThreadedExecutor()  # one executor for the run (rclpy.spin_once adds and removes the node per call)
    executor.add_node(node)
    try:
        while rclpy.ok() and not stop:
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        print(
            f"[INFO] stand-in robot: {node.steps} steps, {node.resets} resets, {node.bad_commands} bad commands",
            flush=True,
        )  # the context may be shut down (SIGINT): not through rosout
        executor.remove_node(node)
        executor.shutdown(timeout_sec=5.0)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.default_int_handler)
    sys.exit(main())
