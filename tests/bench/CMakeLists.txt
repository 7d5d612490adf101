# hitpr-verify-eval end to end on a generated raw KITTI sequence.
add_test(NAME verify_eval_cli
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/verify_eval_cli.py $<TARGET_FILE:hitpr-cloud>
    $<TARGET_FILE:hitpr-verify-eval>)
set_tests_properties(verify_eval_cli PROPERTIES TIMEOUT 300)
