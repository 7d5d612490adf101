add_library(hitpr_common
  point_cloud.cc
  runtime.cc
  strings.cc
)
target_include_directories(hitpr_common PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/..> $<INSTALL_INTERFACE:include>)
target_link_libraries(hitpr_common
  PUBLIC absl::status absl::statusor absl::strings absl::span
  PRIVATE hitpr_warnings)
