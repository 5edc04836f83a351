add_executable(store_test estimator_store_test.cc sqlite_test.cc)
target_link_libraries(store_test PRIVATE ccbeta_store GTest::gtest_main)
ccbeta_warnings(store_test)
gtest_discover_tests(store_test)
