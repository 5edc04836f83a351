# Cluster mode (issue 21): etcd as the coordinator, over its own gRPC API.
add_library(ccbeta_cluster etcd_client.cc)
target_include_directories(ccbeta_cluster PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_cluster
  PUBLIC ccbeta_etcd_proto absl::status absl::statusor absl::time
  PRIVATE absl::strings)
ccbeta_warnings(ccbeta_cluster)
