add_executable(access_test access_test.cc)
target_link_libraries(access_test PRIVATE ccbeta_access GTest::gtest_main)
ccbeta_warnings(access_test)
gtest_discover_tests(access_test DISCOVERY_TIMEOUT 60)

add_executable(security_test security_test.cc)
target_link_libraries(security_test PRIVATE ccbeta_test_support ccbeta_server ccbeta_client GTest::gtest_main)
target_compile_definitions(security_test PRIVATE
                           MAKE_CERTS="${PROJECT_SOURCE_DIR}/deploy/make-certs.sh")
ccbeta_warnings(security_test)
gtest_discover_tests(security_test DISCOVERY_TIMEOUT 60)
