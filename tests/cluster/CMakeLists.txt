# Cluster mode against real etcd members (Debian's etcd-server) on unix
# sockets: no TCP port to race for.

# One test binary of NAME.cc, linked with the cluster library and LIBS.
function(ccbeta_cluster_test name)
  add_executable(${name} ${name}.cc)
  target_link_libraries(${name} PRIVATE ccbeta_cluster ${ARGN} GTest::gtest_main)
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR})
  ccbeta_warnings(${name})
  # The failover tests drive a node at full speed (a slowed replica, a
  # 16,384-entry table as fast as durability allows) and time joins: beside
  # another cluster test under the sanitizer build they starved it (a node
  # not serving in 30 s, seen in CI). They run alone.
  if(name STREQUAL "failover_test")
    gtest_discover_tests(${name} PROPERTIES TIMEOUT 180 RUN_SERIAL TRUE)
  else()
    gtest_discover_tests(${name} PROPERTIES TIMEOUT 180)
  endif()
endfunction()

ccbeta_cluster_test(etcd_client_test ccbeta_base)
ccbeta_cluster_test(placement_test ccbeta_base)
ccbeta_cluster_test(cluster_view_test ccbeta_base)
# Real ccbetad processes.
foreach(name node_test routing_test replication_test failover_test campaign_test
             peer_security_test)
  ccbeta_cluster_test(${name} ccbeta_test_support ccbeta_store nlohmann_json::nlohmann_json)
  target_compile_definitions(${name} PRIVATE CCBETAD_PATH="$<TARGET_FILE:ccbetad>"
                                             CCBETA_CLI_PATH="$<TARGET_FILE:ccbeta>")
  add_dependencies(${name} ccbetad ccbeta)
endforeach()
# TLS between nodes, with certificates made at test time.
target_compile_definitions(peer_security_test
                           PRIVATE MAKE_CERTS="${PROJECT_SOURCE_DIR}/deploy/make-certs.sh")
