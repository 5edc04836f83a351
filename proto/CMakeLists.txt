# The API, generated once into one library (`ccbeta_proto`) that every gRPC
# user links: message classes, the service stubs, and the mock stub
# (generate_mock_code) for client tests.
# Also the standard health protocol (grpc/health/v1/health.proto, see its
# header), which ccbetad serves itself.
set(proto_src
  ${CMAKE_CURRENT_SOURCE_DIR}/ccbeta/v1/ccbeta.proto
  ${CMAKE_CURRENT_SOURCE_DIR}/grpc/health/v1/health.proto
)
set(gen_dir ${CMAKE_CURRENT_BINARY_DIR}/gen)
set(gen_files
  ${gen_dir}/ccbeta/v1/ccbeta.pb.cc
  ${gen_dir}/ccbeta/v1/ccbeta.pb.h
  ${gen_dir}/ccbeta/v1/ccbeta.grpc.pb.cc
  ${gen_dir}/ccbeta/v1/ccbeta.grpc.pb.h
  ${gen_dir}/ccbeta/v1/ccbeta_mock.grpc.pb.h
  ${gen_dir}/grpc/health/v1/health.pb.cc
  ${gen_dir}/grpc/health/v1/health.pb.h
  ${gen_dir}/grpc/health/v1/health.grpc.pb.cc
  ${gen_dir}/grpc/health/v1/health.grpc.pb.h
  ${gen_dir}/grpc/health/v1/health_mock.grpc.pb.h
)
find_program(GRPC_CPP_PLUGIN grpc_cpp_plugin REQUIRED)
add_custom_command(
  OUTPUT ${gen_files}
  COMMAND ${CMAKE_COMMAND} -E make_directory ${gen_dir}
  COMMAND protobuf::protoc
          --proto_path=${CMAKE_CURRENT_SOURCE_DIR}
          --cpp_out=${gen_dir}
          --grpc_out=generate_mock_code=true:${gen_dir}
          --plugin=protoc-gen-grpc=${GRPC_CPP_PLUGIN}
          ${proto_src}
  DEPENDS ${proto_src}
  COMMENT "Generating C++ and gRPC code from ccbeta/v1/ccbeta.proto and grpc/health/v1/health.proto"
  VERBATIM
)
add_library(ccbeta_proto ${gen_files})
target_include_directories(ccbeta_proto SYSTEM PUBLIC $<BUILD_INTERFACE:${gen_dir}>
                                                      $<INSTALL_INTERFACE:include/ccbeta>)
target_link_libraries(ccbeta_proto PUBLIC protobuf::libprotobuf gRPC::grpc++)

# Replication between cluster nodes (ccbeta/replication/v1/replication.proto):
# the server's alone, not part of the client SDK.
set(replication_gen
  ${gen_dir}/ccbeta/replication/v1/replication.pb.cc
  ${gen_dir}/ccbeta/replication/v1/replication.pb.h
  ${gen_dir}/ccbeta/replication/v1/replication.grpc.pb.cc
  ${gen_dir}/ccbeta/replication/v1/replication.grpc.pb.h
)
add_custom_command(
  OUTPUT ${replication_gen}
  COMMAND protobuf::protoc
          --proto_path=${CMAKE_CURRENT_SOURCE_DIR}
          --cpp_out=${gen_dir}
          --grpc_out=${gen_dir}
          --plugin=protoc-gen-grpc=${GRPC_CPP_PLUGIN}
          ccbeta/replication/v1/replication.proto
  DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/ccbeta/replication/v1/replication.proto ${gen_files}
  COMMENT "Generating C++ and gRPC code from ccbeta/replication/v1/replication.proto"
  VERBATIM
)
add_library(ccbeta_replication_proto ${replication_gen})
target_link_libraries(ccbeta_replication_proto PUBLIC ccbeta_proto)
add_subdirectory(etcd)
