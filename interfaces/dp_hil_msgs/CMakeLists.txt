cmake_minimum_required(VERSION 3.8)
project(dp_hil_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

# The .msg files are also what dp-hil's Python codecs and MCAP schemas are read from
# (interfaces/messages.py), so the ROS 2 types and the project's bytes cannot drift apart.
rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/BridgeStatus.msg"
  "msg/ControllerInput.msg"
  "msg/ControllerStatus.msg"
  "msg/LivelinessEvent.msg"
  "msg/RawSample.msg"
  "msg/ThrusterCommand.msg"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
