add_executable(hitpr-server-bench server_bench.cc)
target_link_libraries(hitpr-server-bench PRIVATE hitpr_server_grpc faiss hitpr_model_config CLI11::CLI11 hitpr_warnings)

# Loop-closure verification on real kitti-bev frames (docs/verification.md).
add_executable(hitpr-verify-eval verify_eval.cc verify_eval_runner.cc)
target_link_libraries(hitpr-verify-eval PRIVATE hitpr_verification hitpr_registration hitpr_pointcloud hitpr_model_config CLI11::CLI11
  Eigen3::Eigen absl::str_format hitpr_warnings)

# The local spectra's VLAD per radial shell of columns (model/default/README.md).
add_executable(hitpr-shell-vlad shell_vlad.cc)
target_link_libraries(hitpr-shell-vlad PRIVATE hitpr_model hitpr_model_config hitpr_pointcloud
  absl::statusor absl::strings hitpr_warnings)
