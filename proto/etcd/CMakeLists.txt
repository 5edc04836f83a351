# etcd's v3 API (cluster mode's coordinator: server/cluster/), generated at
# build time into one library (`ccbeta_etcd_proto`) from the .proto files
# Debian ships: etcd's in golang-etcd-server-dev, and what they import,
# gogoproto's (golang-github-gogo-protobuf-dev) and googleapis' HTTP
# annotations (golang-github-grpc-ecosystem-grpc-gateway-dev). Their options
# mean nothing to C++, but the generated code refers to those files'
# descriptors, so they are compiled too. No generated code is kept in the
# tree.
set(gocode /usr/share/gocode/src)
find_path(ETCD_PROTO_ROOT etcd/etcdserver/etcdserverpb/rpc.proto
          PATHS ${gocode}/go.etcd.io NO_DEFAULT_PATH REQUIRED)
find_path(GOGO_PROTO_ROOT gogoproto/gogo.proto
          PATHS ${gocode}/github.com/gogo/protobuf NO_DEFAULT_PATH REQUIRED)
find_path(GOOGLEAPIS_PROTO_ROOT google/api/annotations.proto
          PATHS ${gocode}/github.com/grpc-ecosystem/grpc-gateway/third_party/googleapis
          NO_DEFAULT_PATH REQUIRED)

set(etcd_protos
  etcd/etcdserver/etcdserverpb/rpc.proto
  etcd/mvcc/mvccpb/kv.proto
  etcd/auth/authpb/auth.proto
  gogoproto/gogo.proto
  google/api/annotations.proto
  google/api/http.proto
)
set(gen_dir ${CMAKE_CURRENT_BINARY_DIR}/gen)
set(gen_files
  ${gen_dir}/etcd/etcdserver/etcdserverpb/rpc.grpc.pb.cc
  ${gen_dir}/etcd/etcdserver/etcdserverpb/rpc.grpc.pb.h
)
set(proto_inputs)
foreach(p ${etcd_protos})
  string(REGEX REPLACE "\\.proto$" "" stem ${p})
  list(APPEND gen_files ${gen_dir}/${stem}.pb.cc ${gen_dir}/${stem}.pb.h)
endforeach()
foreach(p etcd/etcdserver/etcdserverpb/rpc.proto etcd/mvcc/mvccpb/kv.proto
          etcd/auth/authpb/auth.proto)
  list(APPEND proto_inputs ${ETCD_PROTO_ROOT}/${p})
endforeach()
list(APPEND proto_inputs ${GOGO_PROTO_ROOT}/gogoproto/gogo.proto
                         ${GOOGLEAPIS_PROTO_ROOT}/google/api/annotations.proto
                         ${GOOGLEAPIS_PROTO_ROOT}/google/api/http.proto)
set(proto_path --proto_path=${ETCD_PROTO_ROOT} --proto_path=${GOGO_PROTO_ROOT}
               --proto_path=${GOOGLEAPIS_PROTO_ROOT})
add_custom_command(
  OUTPUT ${gen_files}
  COMMAND ${CMAKE_COMMAND} -E make_directory ${gen_dir}
  COMMAND protobuf::protoc ${proto_path} --cpp_out=${gen_dir} ${etcd_protos}
  COMMAND protobuf::protoc ${proto_path} --grpc_out=${gen_dir}
          --plugin=protoc-gen-grpc=${GRPC_CPP_PLUGIN} etcd/etcdserver/etcdserverpb/rpc.proto
  DEPENDS ${proto_inputs}
  COMMENT "Generating C++ and gRPC code from Debian's etcd v3 .proto files"
  VERBATIM
)
add_library(ccbeta_etcd_proto ${gen_files})
target_include_directories(ccbeta_etcd_proto SYSTEM PUBLIC $<BUILD_INTERFACE:${gen_dir}>)
target_link_libraries(ccbeta_etcd_proto PUBLIC protobuf::libprotobuf gRPC::grpc++)
