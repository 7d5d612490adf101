# Test helpers: where ../shared/data lives (tests that need it skip when it is absent).
add_library(hitpr_test_support INTERFACE)
target_include_directories(hitpr_test_support INTERFACE ${PROJECT_SOURCE_DIR})
target_compile_definitions(hitpr_test_support INTERFACE
  HITPR_DEFAULT_SHARED_DATA="${PROJECT_SOURCE_DIR}/../shared/data")

add_subdirectory(common)
add_subdirectory(pointcloud)
if(NOT HITPR_MODEL_ONLY)
  add_subdirectory(bag)
endif()
# The suites below need the model and the server (the client's run against a real one).
if(HITPR_CLIENT_ONLY)
  return()
endif()
add_subdirectory(model)
if(NOT HITPR_MODEL_ONLY)
  add_subdirectory(server)
endif()

if(NOT HITPR_MODEL_ONLY)
  add_subdirectory(client)
  add_subdirectory(bench)
  if(GRPC_PYTHON_PLUGIN)
    add_test(NAME python_example_client
      COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/python/run_example.sh ${CMAKE_BINARY_DIR} ${PROJECT_SOURCE_DIR})
    set_tests_properties(python_example_client PROPERTIES TIMEOUT 120)
  endif()
endif()

if(NOT HITPR_MODEL_ONLY)
  # The README's Quick start block, extracted from README.md and run as written.
  add_test(NAME readme_quickstart
    COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/readme/quickstart_test.py ${PROJECT_SOURCE_DIR}
            $<TARGET_FILE_DIR:hitpr-server>)
  set_tests_properties(readme_quickstart PROPERTIES TIMEOUT 600)
  # The paper configuration trained by the project's trainer, then served by hitpr-server.
  add_test(NAME paper_checkpoint_served
    COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/model/paper_serve_test.py
            $<TARGET_FILE_DIR:hitpr-server>)
  set_tests_properties(paper_checkpoint_served PROPERTIES TIMEOUT 600)
  # hitpr_ros against a real roscore and hitpr-server, a bag played with rosbag play.
  if(HITPR_ROS_NODE)
    add_test(NAME ros_node
      COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/ros/node_test.py ${PROJECT_SOURCE_DIR}
              $<TARGET_FILE_DIR:hitpr-server>)
    set_tests_properties(ros_node PROPERTIES TIMEOUT 600)
  endif()
  # The ROS 2 example against the client library (ROS 2 itself stands in: tests/ros/ros2_stubs).
  add_test(NAME ros2_example_compiles
    COMMAND ${CMAKE_CXX_COMPILER} -std=c++17 -fsyntax-only -Wall -Wextra -Werror
            -I${CMAKE_CURRENT_SOURCE_DIR}/ros/ros2_stubs -I${PROJECT_SOURCE_DIR}
            -I${CMAKE_BINARY_DIR}/proto/gen
            ${PROJECT_SOURCE_DIR}/examples/ros2/hitpr_ros2/src/hitpr_ros2_node.cpp)
  add_test(NAME deploy_manifests
    COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/deploy/check_deploy.py ${PROJECT_SOURCE_DIR} ${CMAKE_BINARY_DIR})
  set_tests_properties(deploy_manifests PROPERTIES TIMEOUT 120)
endif()

# libFuzzer smoke run: every target 15 s (scripts/fuzz.sh SECONDS for longer runs). Needs clang.
find_program(CLANGXX clang++)
if(CLANGXX AND NOT HITPR_MODEL_ONLY)
  add_test(NAME fuzz_smoke COMMAND bash ${PROJECT_SOURCE_DIR}/scripts/fuzz.sh 15)
  set_tests_properties(fuzz_smoke PROPERTIES TIMEOUT 900
    ENVIRONMENT "HITPR_FUZZ_BUILD_DIR=${CMAKE_BINARY_DIR}/fuzz")
endif()
