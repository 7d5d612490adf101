# libFuzzer targets (clang only): the PCD / KITTI .bin / PNV .bin readers, preprocessing,
# gRPC request decoding/validation (PointCloud2 layouts included), and the ROS message decoders. A separate project so that only the code under test is
# built with the fuzzer and sanitizers (no LibTorch, no FAISS):
#   CXX=clang++ cmake -S fuzz -B build-fuzz -G Ninja && ninja -C build-fuzz
# scripts/fuzz.sh builds and runs them.
cmake_minimum_required(VERSION 3.18)
project(hitpr_fuzz LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "fuzz/: libFuzzer needs clang (CXX=clang++)")
endif()
find_program(CCACHE_PROGRAM ccache)
if(CCACHE_PROGRAM)
  set(CMAKE_CXX_COMPILER_LAUNCHER "${CCACHE_PROGRAM}")
endif()
set(SAN "-fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer")
set(CMAKE_CXX_FLAGS "${CMAKE_CXX_FLAGS} -O1 -g ${SAN} -fsanitize=fuzzer-no-link")
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
set(ROOT ${CMAKE_CURRENT_SOURCE_DIR}/..)

find_package(Threads REQUIRED)
find_package(absl CONFIG REQUIRED)
find_package(PNG REQUIRED)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(nanoflann REQUIRED)
find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)

add_library(hitpr_warnings INTERFACE)
set(HITPR_MODEL_ONLY ON)  # pointcloud/ without its CLI
add_subdirectory(${ROOT}/common common)
add_subdirectory(${ROOT}/pointcloud pointcloud)
set(HITPR_MODEL_ONLY OFF)
add_subdirectory(${ROOT}/proto proto)
add_library(hitpr_decode ${ROOT}/server/grpc/decode.cc)
target_link_libraries(hitpr_decode PUBLIC hitpr_proto hitpr_common)

add_library(hitpr_ros_messages ${ROOT}/bag/messages.cc)
target_link_libraries(hitpr_ros_messages PUBLIC hitpr_pointcloud hitpr_common absl::statusor)

foreach(t pcd bin preprocess request ros)
  add_executable(fuzz_${t} fuzz_${t}.cc)
  target_link_libraries(fuzz_${t} PRIVATE hitpr_pointcloud hitpr_decode hitpr_ros_messages
                        absl::str_format)
  target_link_options(fuzz_${t} PRIVATE -fsanitize=fuzzer,address,undefined)
endforeach()
