cmake_minimum_required(VERSION 3.8)
project(dac_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Transition.msg"
  "msg/Observation.msg"
  "msg/Action.msg"
  "msg/PolicyWeights.msg"
  "msg/EpisodeResult.msg"
  "msg/EvaluationResult.msg"
  "msg/Status.msg"
  "msg/TrainerAck.msg"
  "msg/TransitionBatch.msg"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime std_msgs)
ament_package()
