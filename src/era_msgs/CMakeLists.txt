cmake_minimum_required(VERSION 3.16)
project(era_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(trajectory_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ClutchCommand.msg"
  "msg/ActuatorState.msg"
  "msg/Transition.msg"
  "msg/EpisodeSummary.msg"
  "srv/ResetEpisode.srv"
  "action/FollowTrajectory.action"
  DEPENDENCIES std_msgs trajectory_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
