add_executable(base_test backoff_test.cc mutex_checks_test.cc thread_nice_test.cc)
target_link_libraries(base_test PRIVATE ccbeta_base GTest::gtest_main)
ccbeta_warnings(base_test)
gtest_discover_tests(base_test)
