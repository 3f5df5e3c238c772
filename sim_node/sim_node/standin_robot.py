"""`ros2 run sim_node standin_robot`: the stand-in robot (dac_ros/ros/standin_robot.py, docs/robot.md), a MuJoCo
task that speaks only standard messages. Its rclpy node lives in dac_ros/ros/, the one package that imports rclpy."""

from dac_ros.ros.standin_robot import main

__all__ = ["main"]

if __name__ == "__main__":
    raise SystemExit(main())
