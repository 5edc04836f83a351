# Cluster mode against real etcd members (Debian's etcd-server) on unix
# sockets: no TCP port to race for.
add_executable(etcd_client_test etcd_client_test.cc)
target_link_libraries(etcd_client_test PRIVATE ccbeta_cluster ccbeta_base GTest::gtest_main)
target_include_directories(etcd_client_test PRIVATE ${PROJECT_SOURCE_DIR})
ccbeta_warnings(etcd_client_test)
gtest_discover_tests(etcd_client_test PROPERTIES TIMEOUT 120)
