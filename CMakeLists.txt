cmake_minimum_required(VERSION 3.18)
project(hitpr VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

# HITPR_MODEL_ONLY builds common/, pointcloud/ and model/ with LibTorch and CMake alone
# (no gRPC, FAISS, SQLite, spdlog), for GPU machines that only have PyTorch's LibTorch.
option(HITPR_MODEL_ONLY "Build only common/, pointcloud/ and model/ (LibTorch + CMake)" OFF)
# HITPR_CLIENT_ONLY builds what a robot links (common/, pointcloud/, proto/, client/ and the
# hitpr CLI) without LibTorch, FAISS or SQLite.
option(HITPR_CLIENT_ONLY "Build only common/, pointcloud/, proto/ and client/ (no LibTorch, FAISS, SQLite)" OFF)
if(HITPR_MODEL_ONLY AND HITPR_CLIENT_ONLY)
  message(FATAL_ERROR "HITPR_MODEL_ONLY and HITPR_CLIENT_ONLY exclude each other")
endif()
option(HITPR_BUILD_TESTS "Build the GoogleTest suites" ON)
# Sanitizers for every target: "address" (AddressSanitizer + UndefinedBehaviorSanitizer) or
# "thread" (ThreadSanitizer). The system libraries (LibTorch, gRPC, FAISS) stay uninstrumented.
set(HITPR_SANITIZE "" CACHE STRING "address, thread or empty")
if(HITPR_SANITIZE STREQUAL "address")
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
elseif(HITPR_SANITIZE STREQUAL "thread")
  add_compile_options(-fsanitize=thread -fno-omit-frame-pointer)
  add_link_options(-fsanitize=thread)
elseif(NOT HITPR_SANITIZE STREQUAL "")
  message(FATAL_ERROR "HITPR_SANITIZE='${HITPR_SANITIZE}': expected address, thread or empty")
endif()

find_program(CCACHE_PROGRAM ccache)
if(CCACHE_PROGRAM)
  set(CMAKE_CXX_COMPILER_LAUNCHER "${CCACHE_PROGRAM}")
endif()

set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
set(CMAKE_LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib)
set(CMAKE_ARCHIVE_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib)

# Warnings for our own code only (an interface target every hitpr target links privately),
# errors with GCC (what CI builds with). Sanitizer builds and clang (the fuzz targets) keep
# them warnings: their optimisers report false positives (-Wmaybe-uninitialized and the like).
option(HITPR_WERROR "Treat warnings in hitpr's own code as errors (GCC, no sanitizer)" ON)
add_library(hitpr_warnings INTERFACE)
target_compile_options(hitpr_warnings INTERFACE -Wall -Wextra -Wshadow -Wno-unused-parameter)
if(HITPR_WERROR AND CMAKE_CXX_COMPILER_ID STREQUAL "GNU" AND HITPR_SANITIZE STREQUAL "")
  target_compile_options(hitpr_warnings INTERFACE -Werror)
endif()

find_package(Threads REQUIRED)
find_package(OpenMP)

# absl: Debian ships a CMake config; a GPU machine without it installs libabsl-dev (or
# abseil from source) even for HITPR_MODEL_ONLY.
find_package(absl CONFIG QUIET)
if(NOT absl_FOUND)
  if(HITPR_MODEL_ONLY)
    message(FATAL_ERROR "absl not found: install libabsl-dev (or abseil from source)")
  else()
    message(FATAL_ERROR "absl not found: run scripts/install-deps.sh")
  endif()
endif()

find_package(PNG REQUIRED)
# Loop-closure verification (pointcloud/registration.cc): header-only Eigen and nanoflann.
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(nanoflann REQUIRED)
# LibTorch: found without a prefix path on Debian; on GPU machines pass
# -DCMAKE_PREFIX_PATH=$(python3 -c 'import torch; print(torch.utils.cmake_prefix_path)').
# Its imported targets are directory-scoped, hence found here for every folder that uses it.
if(NOT HITPR_CLIENT_ONLY)
  find_package(Torch REQUIRED)
endif()

if(HITPR_BUILD_TESTS)
  find_package(GTest REQUIRED)
  include(GoogleTest)
  enable_testing()
endif()

if(NOT HITPR_MODEL_ONLY)
  find_package(CLI11 CONFIG REQUIRED)
  find_package(Protobuf REQUIRED)         # FindProtobuf: Debian ships no config file
  find_package(gRPC CONFIG REQUIRED)
  if(NOT HITPR_CLIENT_ONLY)
    find_package(faiss CONFIG REQUIRED)
    find_package(spdlog CONFIG REQUIRED)
    find_package(yaml-cpp CONFIG REQUIRED)
    pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)  # Prometheus /metrics
    pkg_check_modules(LIBPQ REQUIRED IMPORTED_TARGET libpq)  # the postgres store
  endif()
  # bag/: ROS 2 bags need SQLite, lz4 and zstd; ROS 1 bags Debian's librosbag (optional: without
  # it `--format rosbag` says so).
  find_package(SQLite3 REQUIRED)
  find_package(PkgConfig REQUIRED)
  pkg_check_modules(LZ4 REQUIRED IMPORTED_TARGET liblz4)
  pkg_check_modules(ZSTD REQUIRED IMPORTED_TARGET libzstd)
  find_package(ZLIB REQUIRED)
  # Debian's rosbag.pc requires a pluginlib.pc that no package ships: the libraries by name.
  # Its bag.h includes pluginlib (Debian packages ROS 2's), which includes class_loader,
  # rcpputils, rcutils and ament_index_cpp, each under a folder of its own name.
  find_path(ROSBAG_INCLUDE_DIR rosbag/bag.h)
  set(ROSBAG_INCLUDE_DIRS ${ROSBAG_INCLUDE_DIR})
  foreach(dep pluginlib class_loader rcpputils rcutils ament_index_cpp)
    find_path(ROSBAG_${dep}_DIR NAMES ${dep} PATH_SUFFIXES ${dep} NO_CACHE)
    if(ROSBAG_${dep}_DIR)
      list(APPEND ROSBAG_INCLUDE_DIRS ${ROSBAG_${dep}_DIR})
    endif()
  endforeach()
  find_library(ROSBAG_LIBRARY rosbag)
  find_library(ROSBAG_STORAGE_LIBRARY rosbag_storage)
  find_library(ROSTIME_LIBRARY rostime)
  find_library(ROSCPP_SERIALIZATION_LIBRARY roscpp_serialization)
  find_library(ROS_CPP_COMMON_LIBRARY cpp_common)
  if(ROSBAG_INCLUDE_DIR AND ROSBAG_LIBRARY AND ROSBAG_STORAGE_LIBRARY AND ROSTIME_LIBRARY
     AND ROSCPP_SERIALIZATION_LIBRARY AND ROS_CPP_COMMON_LIBRARY)
    set(ROSBAG_FOUND TRUE)
  endif()
endif()

add_subdirectory(common)
add_subdirectory(pointcloud)
if(NOT HITPR_CLIENT_ONLY)
  add_subdirectory(model)
endif()
if(NOT HITPR_MODEL_ONLY)
  add_subdirectory(proto)
  add_subdirectory(bag)
  if(NOT HITPR_CLIENT_ONLY)
    add_subdirectory(server)
  endif()
  add_subdirectory(client)
  add_subdirectory(ros)
  # The ROS 2 node: only where rclcpp is found (ROS 2 is not packaged for Debian 12).
  find_package(rclcpp QUIET)
  if(rclcpp_FOUND)
    add_subdirectory(examples/ros2/hitpr_ros2)
  endif()
  if(NOT HITPR_CLIENT_ONLY)
    add_subdirectory(bench)
  endif()
endif()
if(HITPR_BUILD_TESTS)
  add_subdirectory(tests)
endif()
