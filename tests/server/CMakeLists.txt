add_executable(hitpr_server_test core_test.cc reembed_test.cc verify_test.cc place_views_test.cc store_test.cc snapshot_test.cc index_test.cc batcher_test.cc service_test.cc
  replica_test.cc
  poisoned_model.cc
  config_test.cc
  ivf_scan_test.cc)
target_link_libraries(hitpr_server_test PRIVATE hitpr_server_config hitpr_test_support hitpr_model_internal
  SQLite::SQLite3 faiss GTest::gtest_main GTest::gmock hitpr_warnings)
target_compile_definitions(hitpr_server_test PRIVATE
  HITPR_SERVER_BINARY="$<TARGET_FILE:hitpr-server>")
add_dependencies(hitpr_server_test hitpr-server)
gtest_discover_tests(hitpr_server_test DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 300)

add_test(NAME server_include_graph
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/include_graph.py ${PROJECT_SOURCE_DIR})
