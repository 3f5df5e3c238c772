# The stand-in robot on Hopper-v5 through the bridge (dac-launch robot:=<this file> demos:=bags/hopper).
task: Hopper-v5
rate_hz: 50
tick_on: /joint_states   # a step on each JointState: the robot's clock paces the bridge
observation:
  max_age: 0.1
  sources:
    - {type: joint_state, topic: /joint_states, field: position, joints: [rootz, rooty, thigh_joint, leg_joint, foot_joint]}
    - {type: joint_state, topic: /joint_states, field: velocity, joints: [rootx, rootz, rooty, thigh_joint, leg_joint, foot_joint], clip: [-10.0, 10.0]}
action:
  controller: effort_controller
  joints: [thigh_joint, leg_joint, foot_joint]
  lower: [-1.0, -1.0, -1.0]
  upper: [1.0, 1.0, 1.0]
  hold: zero
  deadline: 0.015   # s; stepping on JointState, an answer in by then reaches the robot before its next step
reward:
  topic: /standin/reward
episode:
  max_steps: 1000
  end_topic: /standin/terminated
  reset_service: /standin/reset
safety:
  estop_topic: /estop
standin: true
