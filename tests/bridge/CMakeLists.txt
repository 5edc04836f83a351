add_executable(bridge_protocol_test protocol_test.cc)
target_link_libraries(bridge_protocol_test PRIVATE ccbeta_bridge GTest::gtest_main)
ccbeta_warnings(bridge_protocol_test)
gtest_discover_tests(bridge_protocol_test)

# Real processes: ccbetad, the fake robot and the bridge.
add_executable(bridge_test bridge_test.cc)
target_link_libraries(bridge_test PRIVATE ccbeta_test_support ccbeta_client GTest::gtest_main)
target_compile_definitions(bridge_test PRIVATE CCBETA_BIN_DIR="${PROJECT_BINARY_DIR}")
add_dependencies(bridge_test ccbetad ccbeta-fakebot ccbeta-bridge)
ccbeta_warnings(bridge_test)
gtest_discover_tests(bridge_test DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 120)
