add_executable(hitpr_model_test
  cells_test.cc
  config_test.cc
  eval_test.cc
  pnv_protocol_test.cc
  train_test.cc
  trainer_test.cc
  extractor_test.cc
  net_test.cc)
target_link_libraries(hitpr_model_test PRIVATE hitpr_model_internal hitpr_pointcloud hitpr_test_support
  GTest::gtest_main GTest::gmock hitpr_warnings)
gtest_discover_tests(hitpr_model_test DISCOVERY_TIMEOUT 60)
