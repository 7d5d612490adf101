# bag/: ROS bags in (ROS 1 through librosbag when found, ROS 2 MCAP and .db3), decoded into
# clouds and poses for the `hitpr` CLI. -> common, pointcloud (its Pose type); not part of the
# installed client library.
add_library(hitpr_bag messages.cc reader.cc mcap.cc db3.cc trajectory.cc source.cc)
target_link_libraries(hitpr_bag
  PUBLIC hitpr_common hitpr_pointcloud absl::statusor
  PRIVATE SQLite::SQLite3 PkgConfig::LZ4 PkgConfig::ZSTD ZLIB::ZLIB Eigen3::Eigen absl::strings
          hitpr_warnings)
if(ROSBAG_FOUND)
  target_sources(hitpr_bag PRIVATE ros1.cc)
  target_compile_definitions(hitpr_bag PRIVATE HITPR_HAS_ROSBAG1=1)
  target_include_directories(hitpr_bag SYSTEM PRIVATE ${ROSBAG_INCLUDE_DIRS})
  target_link_libraries(hitpr_bag PRIVATE ${ROSBAG_LIBRARY} ${ROSBAG_STORAGE_LIBRARY}
                        ${ROSCPP_SERIALIZATION_LIBRARY} ${ROSTIME_LIBRARY} ${ROS_CPP_COMMON_LIBRARY})
  message(STATUS "bag/: ROS 1 bags through ${ROSBAG_LIBRARY}")
else()
  message(STATUS "bag/: librosbag not found; ROS 1 bags are not read (install librosbag-dev)")
endif()
