# model/: the only folder that includes <torch/torch.h>. Builds with LibTorch + CMake alone.


# Torch-free pieces (configuration, FLOP counting, cell generation), usable without LibTorch.
add_library(hitpr_model_config config.cc cells.cc polar_spectrum.cc local_spectra.cc eval/kitti_revisit.cc eval/pnv_protocol.cc eval/scan_context.cc eval/plot.cc train/tuples.cc)
target_link_libraries(hitpr_model_config PUBLIC hitpr_common hitpr_pointcloud PRIVATE hitpr_warnings)
if(OpenMP_CXX_FOUND)
  target_link_libraries(hitpr_model_config PRIVATE OpenMP::OpenMP_CXX)
endif()

add_library(hitpr_model
  bench_runner.cc
  descriptor_extractor.cc
  eval/runner.cc
  internal/checkpoint.cc
  internal/hitpr_net.cc
  train/loss.cc
  train/trainer.cc
)
target_link_libraries(hitpr_model
  PUBLIC hitpr_model_config hitpr_common hitpr_pointcloud
  PRIVATE ${TORCH_LIBRARIES} absl::str_format hitpr_warnings)
if(OpenMP_CXX_FOUND)
  target_link_libraries(hitpr_model PRIVATE OpenMP::OpenMP_CXX)
endif()
target_compile_definitions(hitpr_model PRIVATE
  HITPR_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  HITPR_INSTALL_DATADIR="${CMAKE_INSTALL_PREFIX}/share/hitpr")

# Internal library for model/ tools and tests: exposes the torch network and checkpoints.
add_library(hitpr_model_internal INTERFACE)
target_link_libraries(hitpr_model_internal INTERFACE hitpr_model ${TORCH_LIBRARIES})

add_executable(hitpr-model hitpr_model_main.cc)
target_link_libraries(hitpr-model PRIVATE hitpr_model_internal hitpr_pointcloud absl::str_format hitpr_warnings)

if(NOT HITPR_MODEL_ONLY)
  install(TARGETS hitpr-model RUNTIME DESTINATION bin)
endif()
install(FILES ${CMAKE_CURRENT_SOURCE_DIR}/default/hitpr-default.pt DESTINATION share/hitpr)
