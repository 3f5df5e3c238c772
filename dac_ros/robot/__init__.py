"""The robot bridge as plain logic: no rclpy, no torch, the clock injected (docs/robot.md).

A robot speaks standard ROS 2 messages (sensor_msgs/JointState and friends in, a ros2_control forward command
controller's std_msgs/Float64MultiArray out); the learner and the actor speak this project's messages. The bridge
between them is declared in one YAML file:

- `config`: the YAML's schema (`load_config`), one `RobotConfigError` line naming a missing, extra or bad field;
- `assembly`: the observation from the latest JointState (position, velocity, effort by joint name) and further
  sources (Float64MultiArray, PoseStamped, TwistStamped, Imu) in the declared order, with their stamps' age;
- `safety`: per-joint limits, clipping, the rate limit and the hold command (zero or the last one sent);
- `bridge`: the control step at a fixed rate as a state machine (`Bridge`): stale observations skipped and
  counted, the hold on a late answer, a learner that went away or an e-stop, reward and episode ends from topics
  or functions (with the project's delayed-reward wrapper), resets, evaluation rounds on the robot, and the
  transitions handed to the delivery protocol's `dac_ros.link.Sender` (the bridge is one more sender);
- `importer`: a bag of the robot's own topics turned into demonstrations, aligned by stamps at the bridge's rate.

The ROS side is `dac_ros/ros/robot_io.py` (messages <-> plain values) and `sim_node/robot_bridge.py` (the node).
"""

from dac_ros.robot.config import RobotConfig, RobotConfigError, load_config, parse_config

__all__ = ["RobotConfig", "RobotConfigError", "load_config", "parse_config"]
