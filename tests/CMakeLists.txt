# Test helpers: where ../shared/data lives (tests that need it skip when it is absent).
add_library(hitpr_test_support INTERFACE)
target_include_directories(hitpr_test_support INTERFACE ${PROJECT_SOURCE_DIR})
target_compile_definitions(hitpr_test_support INTERFACE
  HITPR_DEFAULT_SHARED_DATA="${PROJECT_SOURCE_DIR}/../shared/data")

add_subdirectory(common)
add_subdirectory(pointcloud)
add_subdirectory(model)
if(NOT HITPR_MODEL_ONLY)
  add_subdirectory(server)
endif()
