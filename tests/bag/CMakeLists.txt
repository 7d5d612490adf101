add_executable(hitpr_bag_test bag_test.cc)
target_link_libraries(hitpr_bag_test PRIVATE hitpr_bag hitpr_test_support GTest::gtest_main
  GTest::gmock hitpr_warnings)
target_compile_definitions(hitpr_bag_test PRIVATE HITPR_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
gtest_discover_tests(hitpr_bag_test DISCOVERY_TIMEOUT 60)
