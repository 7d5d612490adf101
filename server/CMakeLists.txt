# server/: stores (SQLite, PostgreSQL), index (FAISS), batcher, core and the gRPC service.
# The loop-closure decision alone (hitpr-verify-eval applies it too).
add_library(hitpr_verification verification.cc types.cc)
target_link_libraries(hitpr_verification PUBLIC hitpr_registration hitpr_common absl::str_format
  PRIVATE hitpr_warnings)

add_library(hitpr_server_core
  auth.cc
  batcher.cc
  change_follower.cc
  core.cc
  core_metrics.cc
  reembed.cc
  replica.cc
  index.cc
  ivf_scan.cc
  job_queue.cc
  map_registry.cc
  metrics.cc
  place_cache.cc
  place_views.cc
  snapshot.cc
  store.cc
  store_factory.cc
  store_postgres.cc
  store_sqlite.cc)
target_link_libraries(hitpr_server_core
  PUBLIC hitpr_model hitpr_pointcloud hitpr_packed hitpr_registration hitpr_verification hitpr_common
  PRIVATE faiss SQLite::SQLite3 PkgConfig::LIBPQ spdlog::spdlog hitpr_sha256 hitpr_warnings)

# The IVF scan's dot products vectorise their reductions (omp simd, no OpenMP runtime) for each
# target_clones target.
set_source_files_properties(ivf_scan.cc PROPERTIES COMPILE_OPTIONS -fopenmp-simd)

add_library(hitpr_server_grpc grpc/health.cc grpc/service.cc grpc/server.cc grpc/ingest.cc grpc/snapshots.cc grpc/interceptor.cc grpc/decode.cc)
target_link_libraries(hitpr_server_grpc
  PUBLIC hitpr_server_core hitpr_proto
  PRIVATE gRPC::grpc++_reflection PkgConfig::HTTPLIB spdlog::spdlog hitpr_warnings)

add_library(hitpr_server_config config.cc)
target_link_libraries(hitpr_server_config
  PUBLIC hitpr_server_grpc
  PRIVATE yaml-cpp CLI11::CLI11 hitpr_warnings)

add_executable(hitpr-server hitpr_server_main.cc)
target_link_libraries(hitpr-server PRIVATE hitpr_server_config spdlog::spdlog hitpr_warnings)
install(TARGETS hitpr-server RUNTIME DESTINATION bin)
