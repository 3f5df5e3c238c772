cmake_minimum_required(VERSION 3.8)
project(dac_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)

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
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
