# The bench's own pieces whose mistakes would skew its figures.
add_executable(bench_workload_test workload_test.cc)
target_include_directories(bench_workload_test PRIVATE ${PROJECT_SOURCE_DIR})
target_link_libraries(bench_workload_test PRIVATE GTest::gtest_main)
ccbeta_warnings(bench_workload_test)
gtest_discover_tests(bench_workload_test)
