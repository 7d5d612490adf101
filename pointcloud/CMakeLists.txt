add_library(hitpr_pointcloud
  bev.cc
  dataset.cc
  geometry.cc
  io.cc
  levelling.cc
  preprocess.cc
  sensors.cc
  synthetic.cc
)
target_link_libraries(hitpr_pointcloud
  PUBLIC hitpr_common
  PRIVATE PNG::PNG absl::str_format hitpr_warnings
  # Header-only: needed to build this library, not by whoever links it (hitprClient consumers).
  $<BUILD_INTERFACE:Eigen3::Eigen> $<BUILD_INTERFACE:nanoflann::nanoflann>)

# Loop-closure verification (registration.h): a target of its own, so that the installed client
# library, which links hitpr_pointcloud, ships no verification code. The server and
# hitpr-verify-eval link it.
add_library(hitpr_registration registration.cc)
target_link_libraries(hitpr_registration
  PUBLIC hitpr_pointcloud
  PRIVATE absl::str_format hitpr_warnings Eigen3::Eigen nanoflann::nanoflann)

if(NOT HITPR_MODEL_ONLY)
  # The compact layouts the store keeps (packed.h): a target of its own, so that the client
  # library needs no zstd.
  add_library(hitpr_packed packed.cc)
  target_link_libraries(hitpr_packed
    PUBLIC hitpr_pointcloud
    PRIVATE PkgConfig::ZSTD absl::str_format hitpr_warnings)

  add_executable(hitpr-cloud hitpr_cloud_main.cc)
  target_link_libraries(hitpr-cloud PRIVATE hitpr_pointcloud CLI11::CLI11 absl::str_format hitpr_warnings)
endif()
