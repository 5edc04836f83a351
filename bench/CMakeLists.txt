add_executable(ccbeta-estimator-bench estimator_bench.cc)
target_link_libraries(ccbeta-estimator-bench PRIVATE ccbeta_estimator benchmark::benchmark)
target_compile_options(ccbeta-estimator-bench PRIVATE -fno-math-errno)
ccbeta_warnings(ccbeta-estimator-bench)
