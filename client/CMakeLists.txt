# client/: the library robots link (proto + pointcloud only) and the `hitpr` CLI.
add_library(hitpr_client map_client.cc places.cc wire.cc)
target_include_directories(hitpr_client PUBLIC
  $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}> $<INSTALL_INTERFACE:include>)
target_link_libraries(hitpr_client PUBLIC hitpr_proto hitpr_pointcloud PRIVATE hitpr_warnings)

add_executable(hitpr hitpr_main.cc cli_bag.cc cli_common.cc cli_demo.cc cli_job.cc cli_map_io.cc cli_snapshot.cc)
target_link_libraries(hitpr PRIVATE hitpr_client hitpr_bag hitpr_sha256 CLI11::CLI11 absl::str_format absl::time hitpr_warnings)

# Installable client: a robot project does find_package(hitprClient) and links
# hitpr::hitpr_client (proto + pointcloud + common; no torch, no server).
include(GNUInstallDirs)
include(CMakePackageConfigHelpers)
install(TARGETS hitpr_client hitpr_proto hitpr_pointcloud hitpr_common hitpr_warnings
        EXPORT hitprClientTargets
        ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
        LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
        RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
install(TARGETS hitpr RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
foreach(dir client common pointcloud)
  # Verification (pointcloud/registration.h, target hitpr_registration) is the server's: not
  # installed with the client.
  install(DIRECTORY ${PROJECT_SOURCE_DIR}/${dir}/ DESTINATION include/${dir} FILES_MATCHING PATTERN "*.h"
          PATTERN "registration.h" EXCLUDE)
endforeach()
install(DIRECTORY ${CMAKE_BINARY_DIR}/proto/gen/ DESTINATION include FILES_MATCHING PATTERN "*.h")
install(EXPORT hitprClientTargets NAMESPACE hitpr:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/hitprClient)
configure_package_config_file(${CMAKE_CURRENT_SOURCE_DIR}/hitprClientConfig.cmake.in
  ${CMAKE_CURRENT_BINARY_DIR}/hitprClientConfig.cmake
  INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/hitprClient)
write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/hitprClientConfigVersion.cmake
  VERSION ${PROJECT_VERSION} COMPATIBILITY SameMajorVersion)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/hitprClientConfig.cmake
              ${CMAKE_CURRENT_BINARY_DIR}/hitprClientConfigVersion.cmake
        DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/hitprClient)
