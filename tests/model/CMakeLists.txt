add_executable(hitpr_model_test
  cells_test.cc
  config_test.cc
  eval_test.cc
  runner_test.cc
  pnv_protocol_test.cc
  train_test.cc
  trainer_test.cc
  extractor_test.cc
  net_test.cc
  invariance_test.cc
  polar_spectrum_test.cc
  local_spectra_test.cc)
target_link_libraries(hitpr_model_test PRIVATE hitpr_model_internal hitpr_pointcloud hitpr_test_support
  GTest::gtest_main GTest::gmock hitpr_warnings)
gtest_discover_tests(hitpr_model_test DISCOVERY_TIMEOUT 60)

add_test(NAME pnv_eval_cli COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/pnv_eval_cli.py $<TARGET_FILE:hitpr-model>)
set_tests_properties(pnv_eval_cli PROPERTIES TIMEOUT 300)

add_test(NAME average_cli COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/average_cli.py
  $<TARGET_FILE:hitpr-model> ${PROJECT_SOURCE_DIR}/model/default/hitpr-default.pt)
set_tests_properties(average_cli PROPERTIES TIMEOUT 300)

add_test(NAME derive_cli COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/derive_cli.py
  $<TARGET_FILE:hitpr-model> ${PROJECT_SOURCE_DIR}/model/default/hitpr-default.pt)
set_tests_properties(derive_cli PROPERTIES TIMEOUT 300)

add_test(NAME model_cli_flags COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/cli_flags.py $<TARGET_FILE:hitpr-model>)
set_tests_properties(model_cli_flags PROPERTIES TIMEOUT 120)
