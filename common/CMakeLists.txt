add_library(hitpr_common
  npy.cc
  point_cloud.cc
  point_cloud2.cc
  runtime.cc
  strings.cc
)
target_include_directories(hitpr_common PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/..> $<INSTALL_INTERFACE:include>)
target_link_libraries(hitpr_common
  PUBLIC absl::status absl::statusor absl::strings absl::span
  PRIVATE hitpr_warnings)

# SHA-256 for snapshot files (server and the hitpr CLI; not part of the installed client).
if(NOT HITPR_MODEL_ONLY)
  find_package(OpenSSL REQUIRED COMPONENTS Crypto)
  add_library(hitpr_sha256 sha256.cc)
  target_link_libraries(hitpr_sha256 PUBLIC hitpr_common PRIVATE OpenSSL::Crypto hitpr_warnings)
endif()
