add_executable(client_test client_test.cc)
target_link_libraries(client_test PRIVATE ccbeta_client GTest::gmock GTest::gtest_main)
ccbeta_warnings(client_test)
gtest_discover_tests(client_test)
