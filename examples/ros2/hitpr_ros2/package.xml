<?xml version="1.0"?>
<package format="3">
  <name>hitpr_ros2</name>
  <version>0.1.0</version>
  <description>hitpr map server client node for ROS 2: PointCloud2 + Odometry in, verified loop closures out</description>
  <maintainer email="hitpr@example.invalid">hitpr</maintainer>
  <license>Apache-2.0</license>
  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>rclcpp</depend>
  <depend>sensor_msgs</depend>
  <depend>nav_msgs</depend>
  <depend>builtin_interfaces</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>
  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
