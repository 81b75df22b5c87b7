cmake_minimum_required(VERSION 3.8)
project(navq_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Candidate.msg"
  "msg/Edge.msg"
  "msg/LabelledDetection.msg"
  "msg/ViewDetections.msg"
  "msg/ObservedObject.msg"
  "msg/Instruction.msg"
  "msg/Observation.msg"
  "msg/QFeatures.msg"
  "msg/Decision.msg"
  "msg/EpisodeResult.msg"
  "srv/StartEpisode.srv"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
