add_executable(hitpr_client_test client_test.cc cli_test.cc secure_test.cc failover_test.cc)
target_link_libraries(hitpr_client_test PRIVATE hitpr_client hitpr_server_grpc PkgConfig::HTTPLIB spdlog::spdlog hitpr_test_support
  GTest::gtest_main GTest::gmock hitpr_warnings)
target_compile_definitions(hitpr_client_test PRIVATE HITPR_CLI_BINARY="$<TARGET_FILE:hitpr>"
  HITPR_SERVER_BINARY="$<TARGET_FILE:hitpr-server>"
  HITPR_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
add_dependencies(hitpr_client_test hitpr hitpr-server)
gtest_discover_tests(hitpr_client_test DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 300)
add_test(NAME client_install_consumer
  COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/consumer_test.sh ${CMAKE_BINARY_DIR} ${PROJECT_SOURCE_DIR})
set_tests_properties(client_install_consumer PROPERTIES TIMEOUT 300)
