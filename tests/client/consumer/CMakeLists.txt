# A robot project that installs nothing but the hitpr client: built by a CTest test against
# `cmake --install` of this build.
cmake_minimum_required(VERSION 3.18)
project(hitpr_consumer CXX)
set(CMAKE_CXX_STANDARD 17)
find_package(hitprClient REQUIRED)
add_executable(consumer main.cc)
target_link_libraries(consumer PRIVATE hitpr::hitpr_client)
