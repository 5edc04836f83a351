# The client library against a real ccbetad (no mock stub).
add_executable(client_test client_test.cc)
target_link_libraries(client_test PRIVATE ccbeta_test_support ccbeta_client GTest::gtest_main)
target_compile_definitions(client_test PRIVATE CCBETAD_PATH="$<TARGET_FILE:ccbetad>")
add_dependencies(client_test ccbetad)
ccbeta_warnings(client_test)
gtest_discover_tests(client_test DISCOVERY_TIMEOUT 60)
