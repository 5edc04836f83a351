# Cluster mode against real etcd members (Debian's etcd-server) on unix
# sockets: no TCP port to race for.
add_executable(etcd_client_test etcd_client_test.cc)
target_link_libraries(etcd_client_test PRIVATE ccbeta_cluster ccbeta_base GTest::gtest_main)
target_include_directories(etcd_client_test PRIVATE ${PROJECT_SOURCE_DIR})
ccbeta_warnings(etcd_client_test)
gtest_discover_tests(etcd_client_test PROPERTIES TIMEOUT 120)

add_executable(node_test node_test.cc)
target_link_libraries(node_test PRIVATE ccbeta_cluster ccbeta_test_support GTest::gtest_main
                      nlohmann_json::nlohmann_json)
target_compile_definitions(node_test PRIVATE CCBETAD_PATH="$<TARGET_FILE:ccbetad>")
add_dependencies(node_test ccbetad)
ccbeta_warnings(node_test)
gtest_discover_tests(node_test PROPERTIES TIMEOUT 180)

add_executable(placement_test placement_test.cc)
target_link_libraries(placement_test PRIVATE ccbeta_cluster ccbeta_base GTest::gtest_main)
target_include_directories(placement_test PRIVATE ${PROJECT_SOURCE_DIR})
ccbeta_warnings(placement_test)
gtest_discover_tests(placement_test PROPERTIES TIMEOUT 120)

add_executable(cluster_view_test cluster_view_test.cc)
target_link_libraries(cluster_view_test PRIVATE ccbeta_cluster ccbeta_base GTest::gtest_main)
target_include_directories(cluster_view_test PRIVATE ${PROJECT_SOURCE_DIR})
ccbeta_warnings(cluster_view_test)
gtest_discover_tests(cluster_view_test PROPERTIES TIMEOUT 120)
