# Cluster mode (issue 21): etcd as the coordinator, over its own gRPC API.
add_library(ccbeta_cluster address.cc cluster_view.cc etcd_client.cc node_registration.cc
            placement.cc replica_service.cc replicator.cc table_mover.cc table_router.cc)
target_include_directories(ccbeta_cluster PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_cluster
  PUBLIC ccbeta_etcd_proto ccbeta_replication_proto ccbeta_proto ccbeta_proto_convert ccbeta_core absl::status absl::statusor absl::time absl::synchronization
  PRIVATE absl::strings absl::flat_hash_set nlohmann_json::nlohmann_json OpenSSL::Crypto)
ccbeta_warnings(ccbeta_cluster)
