add_executable(hitpr_pointcloud_test io_test.cc levelling_test.cc preprocess_test.cc bev_test.cc dataset_test.cc synthetic_test.cc
  registration_test.cc packed_test.cc)
target_link_libraries(hitpr_pointcloud_test PRIVATE hitpr_registration hitpr_packed hitpr_pointcloud hitpr_test_support Eigen3::Eigen PkgConfig::ZSTD
  GTest::gtest_main GTest::gmock hitpr_warnings)
gtest_discover_tests(hitpr_pointcloud_test)
