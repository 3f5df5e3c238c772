# The stand-in robot on InvertedPendulum-v5 through the bridge (dac-launch robot:=<this file>; docs/robot.md).
task: InvertedPendulum-v5
rate_hz: 50
tick_on: /joint_states   # a step on each JointState: the robot's clock paces the bridge
observation:
  max_age: 0.1
  sources:
    - {type: joint_state, topic: /joint_states, field: position, joints: [slider, hinge]}
    - {type: joint_state, topic: /joint_states, field: velocity, joints: [slider, hinge]}
action:
  controller: effort_controller
  joints: [slider]
  lower: [-3.0]
  upper: [3.0]
  max_rate: [300.0]
  hold: zero
  deadline: 0.015   # s; stepping on JointState, an answer in by then reaches the robot before its next step
reward:
  topic: /standin/reward
episode:
  max_steps: 1000
  termination: dac_ros.robot.tasks:inverted_pendulum_terminated
  reset_service: /standin/reset
safety:
  estop_topic: /estop
  learner_timeout: 3.0
standin: true
