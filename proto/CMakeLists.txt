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
target_include_directories(hitpr_proto PUBLIC ${GEN_DIR})
target_link_libraries(hitpr_proto PUBLIC protobuf::libprotobuf gRPC::grpc++)
