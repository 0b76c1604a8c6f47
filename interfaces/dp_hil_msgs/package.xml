<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dp_hil_msgs</name>
  <version>0.1.0</version>
  <description>Message types of dp-hil: controller status and inputs, MAVLink bridge status and
    thruster commands, and the recorder's liveliness log and raw-sample wrapper.</description>
  <maintainer email="dp-hil@example.invalid">dp-hil</maintainer>
  <license>MIT</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>std_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
