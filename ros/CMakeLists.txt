# ros/: hitpr_ros, the ROS 1 node (Debian's roscpp, sensor_msgs, nav_msgs), built where
# roscpp is found. Its message hitpr_ros/LoopClosure is generated from msg/ by Debian's gencpp.
# -> client (the library robots link), bag (pose interpolation and keyframes).
find_package(PkgConfig REQUIRED)
pkg_check_modules(ROSCPP IMPORTED_TARGET roscpp)
find_program(HITPR_PYTHON3 python3 PATHS /usr/bin NO_DEFAULT_PATH)
find_file(GENCPP_SCRIPT gen_cpp.py PATHS /usr/lib/gencpp NO_DEFAULT_PATH)
find_path(GENCPP_TEMPLATES msg.h.template PATHS /usr/share/gencpp NO_DEFAULT_PATH)
find_path(SENSOR_MSGS_INCLUDE sensor_msgs/PointCloud2.h)
find_path(NAV_MSGS_INCLUDE nav_msgs/Odometry.h)
if(NOT ROSCPP_FOUND OR NOT GENCPP_SCRIPT OR NOT GENCPP_TEMPLATES OR NOT SENSOR_MSGS_INCLUDE
   OR NOT NAV_MSGS_INCLUDE)
  message(STATUS "ros/: roscpp, gencpp, sensor_msgs or nav_msgs not found; hitpr_ros is not built")
  set(HITPR_ROS_NODE OFF PARENT_SCOPE)
  return()
endif()
set(HITPR_ROS_NODE ON PARENT_SCOPE)

set(gen ${CMAKE_CURRENT_BINARY_DIR}/gen)
add_custom_command(OUTPUT ${gen}/hitpr_ros/LoopClosure.h
  COMMAND ${CMAKE_COMMAND} -E make_directory ${gen}/hitpr_ros
  COMMAND ${HITPR_PYTHON3} ${GENCPP_SCRIPT} ${CMAKE_CURRENT_SOURCE_DIR}/msg/LoopClosure.msg
          -p hitpr_ros -Ihitpr_ros:${CMAKE_CURRENT_SOURCE_DIR}/msg -o ${gen}/hitpr_ros
          -e ${GENCPP_TEMPLATES}
  DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/msg/LoopClosure.msg
  COMMENT "gencpp: hitpr_ros/LoopClosure")
add_custom_target(hitpr_ros_msgs DEPENDS ${gen}/hitpr_ros/LoopClosure.h)

add_executable(hitpr_ros hitpr_ros_main.cc node.cc)
add_dependencies(hitpr_ros hitpr_ros_msgs)
target_include_directories(hitpr_ros PRIVATE ${gen})
target_link_libraries(hitpr_ros PRIVATE hitpr_client hitpr_bag PkgConfig::ROSCPP hitpr_warnings)
install(TARGETS hitpr_ros RUNTIME DESTINATION bin)
install(FILES msg/LoopClosure.msg DESTINATION share/hitpr_ros/msg)
