# hitpr_ros2: the ROS 2 node, an ament package. Build it in a ROS 2 workspace (colcon build)
# after installing hitpr's client library (cmake --install of a hitpr build, which provides
# find_package(hitprClient)); the hitpr build itself adds it only where rclcpp is found.
cmake_minimum_required(VERSION 3.16)
project(hitpr_ros2 CXX)
set(CMAKE_CXX_STANDARD 17)

find_package(ament_cmake REQUIRED)
find_package(rclcpp REQUIRED)
find_package(sensor_msgs REQUIRED)
find_package(nav_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(rosidl_default_generators REQUIRED)
if(NOT TARGET hitpr_client)
  find_package(hitprClient REQUIRED)
  set(HITPR_CLIENT hitpr::hitpr_client)
else()
  set(HITPR_CLIENT hitpr_client)
endif()

rosidl_generate_interfaces(${PROJECT_NAME} msg/LoopClosure.msg DEPENDENCIES builtin_interfaces)
rosidl_get_typesupport_target(msg_target ${PROJECT_NAME} rosidl_typesupport_cpp)

add_executable(hitpr_ros2_node src/hitpr_ros2_node.cpp)
target_link_libraries(hitpr_ros2_node ${HITPR_CLIENT} ${msg_target})
ament_target_dependencies(hitpr_ros2_node rclcpp sensor_msgs nav_msgs)
install(TARGETS hitpr_ros2_node DESTINATION lib/${PROJECT_NAME})
ament_package()
