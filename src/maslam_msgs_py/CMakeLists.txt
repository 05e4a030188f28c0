cmake_minimum_required(VERSION 3.8)
project(maslam_msgs_py)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Detection.msg"
  "msg/Detections.msg"
  "msg/Neighbours.msg"
  "msg/MapState.msg"
  "msg/MotionCommand.msg"
  "msg/Coverage.msg"
  "srv/TakeTurn.srv"
  "srv/GetMap.srv"
  "srv/GetReport.srv"
  "srv/PostTask.srv"
  DEPENDENCIES std_msgs builtin_interfaces
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
