add_library(hitpr_pointcloud
  bev.cc
  dataset.cc
  geometry.cc
  io.cc
  preprocess.cc
  registration.cc
  synthetic.cc
)
target_link_libraries(hitpr_pointcloud
  PUBLIC hitpr_common
  PRIVATE PNG::PNG absl::str_format hitpr_warnings
  # Header-only: needed to build this library, not by whoever links it (hitprClient consumers).
  $<BUILD_INTERFACE:Eigen3::Eigen> $<BUILD_INTERFACE:nanoflann::nanoflann>)

if(NOT HITPR_MODEL_ONLY)
  add_executable(hitpr-cloud hitpr_cloud_main.cc)
  target_link_libraries(hitpr-cloud PRIVATE hitpr_pointcloud CLI11::CLI11 absl::str_format hitpr_warnings)
endif()
