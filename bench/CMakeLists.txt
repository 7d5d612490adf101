add_executable(hitpr-server-bench server_bench.cc)
target_link_libraries(hitpr-server-bench PRIVATE hitpr_server_grpc hitpr_model_config CLI11::CLI11 hitpr_warnings)
