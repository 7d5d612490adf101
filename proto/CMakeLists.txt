# Generated protobuf + gRPC code (with gmock stubs for client tests), one library.
set(HITPR_PROTOS
  ${CMAKE_CURRENT_SOURCE_DIR}/hitpr/v1/hitpr.proto
  ${CMAKE_CURRENT_SOURCE_DIR}/grpc/health/v1/health.proto)
set(GEN_DIR ${CMAKE_CURRENT_BINARY_DIR}/gen)
file(MAKE_DIRECTORY ${GEN_DIR})
set(GEN_SRCS)
foreach(proto ${HITPR_PROTOS})
  file(RELATIVE_PATH rel ${CMAKE_CURRENT_SOURCE_DIR} ${proto})
  string(REGEX REPLACE "\\.proto$" "" stem ${rel})
  set(outs ${GEN_DIR}/${stem}.pb.cc ${GEN_DIR}/${stem}.pb.h ${GEN_DIR}/${stem}.grpc.pb.cc
           ${GEN_DIR}/${stem}.grpc.pb.h ${GEN_DIR}/${stem}_mock.grpc.pb.h)
  add_custom_command(
    OUTPUT ${outs}
    COMMAND ${Protobuf_PROTOC_EXECUTABLE}
      --proto_path=${CMAKE_CURRENT_SOURCE_DIR}
      --cpp_out=${GEN_DIR}
      --grpc_out=generate_mock_code=true:${GEN_DIR}
      --plugin=protoc-gen-grpc=$<TARGET_FILE:gRPC::grpc_cpp_plugin>
      ${proto}
    DEPENDS ${proto}
    COMMENT "protoc ${rel}")
  list(APPEND GEN_SRCS ${GEN_DIR}/${stem}.pb.cc ${GEN_DIR}/${stem}.grpc.pb.cc)
endforeach()
add_library(hitpr_proto ${GEN_SRCS})
target_include_directories(hitpr_proto PUBLIC $<BUILD_INTERFACE:${GEN_DIR}> $<INSTALL_INTERFACE:include>)
target_link_libraries(hitpr_proto PUBLIC protobuf::libprotobuf gRPC::grpc++)

# Python stubs with Debian's protoc and grpc_python_plugin (grpc_tools bundles an old protoc).
find_program(GRPC_PYTHON_PLUGIN grpc_python_plugin)
if(GRPC_PYTHON_PLUGIN)
  set(PY_DIR ${CMAKE_BINARY_DIR}/python)
  file(MAKE_DIRECTORY ${PY_DIR})
  # The health stubs go to the top level (health_pb2): a grpc/health/v1 package would be
  # shadowed by grpcio's own `grpc` package.
  set(PY_OUTS ${PY_DIR}/hitpr/v1/hitpr_pb2.py ${PY_DIR}/hitpr/v1/hitpr_pb2_grpc.py
              ${PY_DIR}/health_pb2.py ${PY_DIR}/health_pb2_grpc.py)
  add_custom_command(
    OUTPUT ${PY_OUTS}
    COMMAND ${Protobuf_PROTOC_EXECUTABLE} --proto_path=${CMAKE_CURRENT_SOURCE_DIR}
      --python_out=${PY_DIR} --grpc_python_out=${PY_DIR}
      --plugin=protoc-gen-grpc_python=${GRPC_PYTHON_PLUGIN}
      ${CMAKE_CURRENT_SOURCE_DIR}/hitpr/v1/hitpr.proto
    COMMAND ${Protobuf_PROTOC_EXECUTABLE} --proto_path=${CMAKE_CURRENT_SOURCE_DIR}/grpc/health/v1
      --python_out=${PY_DIR} --grpc_python_out=${PY_DIR}
      --plugin=protoc-gen-grpc_python=${GRPC_PYTHON_PLUGIN}
      ${CMAKE_CURRENT_SOURCE_DIR}/grpc/health/v1/health.proto
    DEPENDS ${HITPR_PROTOS}
    COMMENT "protoc (python)")
  add_custom_target(hitpr_python ALL DEPENDS ${PY_OUTS})
endif()
