add_executable(ccbeta-estimator-bench estimator_bench.cc)
target_link_libraries(ccbeta-estimator-bench PRIVATE ccbeta_estimator benchmark::benchmark)
target_compile_options(ccbeta-estimator-bench PRIVATE -fno-math-errno)
ccbeta_warnings(ccbeta-estimator-bench)

# Not a timing: proves the benchmark still builds and runs (a few iterations
# of the in-cache cases).
add_test(NAME ccbeta_estimator_bench.smoke
         COMMAND ccbeta-estimator-bench --benchmark_filter=entries:4096/
                 --benchmark_min_time=0.001)
