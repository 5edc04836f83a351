add_executable(ccbeta-estimator-bench estimator_bench.cc)
target_link_libraries(ccbeta-estimator-bench PRIVATE ccbeta_core benchmark::benchmark)
target_compile_options(ccbeta-estimator-bench PRIVATE -fno-math-errno)
ccbeta_warnings(ccbeta-estimator-bench)

# Not a timing: proves the benchmark still builds and runs (a few iterations
# of the in-cache cases).
add_test(NAME ccbeta_estimator_bench.smoke
         COMMAND ccbeta-estimator-bench "--benchmark_filter=entries:4096/|EveryRule"
                 --benchmark_min_time=0.001)

# ccbeta-bench: the service beside a bare gRPC echo of the same messages
# (bench/run_bench.sh starts a ccbetad for it).
# One file per baseline: echo_service (the ceiling), stream_bench (any
# server of the API), redis_baseline, local_baselines (in process, SQLite),
# footprint and shutdown (a ccbetad of its own); ccbeta_bench.cc runs the
# sections.
add_executable(ccbeta-bench ccbeta_bench.cc workload.cc latency_histogram.cc echo_service.cc
               stream_bench.cc redis_baseline.cc local_baselines.cc footprint.cc
               shutdown.cc failover.cc)
pkg_check_modules(HIREDIS REQUIRED IMPORTED_TARGET hiredis)
target_link_libraries(ccbeta-bench PRIVATE ccbeta_client ccbeta_core ccbeta_store CLI11::CLI11
                      absl::str_format PkgConfig::HIREDIS)
target_compile_options(ccbeta-bench PRIVATE -fno-math-errno)
ccbeta_warnings(ccbeta-bench)
# Not a timing: the bench still runs end to end against real servers, every
# section and workload (a 64Ki-entry "big" table), and plots its CSV.
add_test(NAME ccbeta_bench.smoke
         COMMAND ${PROJECT_SOURCE_DIR}/bench/run_bench.sh --count=200 --seconds=0.2
                 --batches=16 --streams=1,2 --big_entries=65536 --drain=20 --repeats=1
                 --plot=${PROJECT_BINARY_DIR}/bench/smoke.png)
set_tests_properties(ccbeta_bench.smoke PROPERTIES
  ENVIRONMENT CCBETA_BUILD_DIR=${PROJECT_BINARY_DIR}
  PASS_REGULAR_EXPRESSION
  "ccbetad big/skewed +[0-9.]+ .*\n.*throughput.*\n.*\n +1 +16 +[0-9]+ +[0-9]+ \\(.*big/skewed +16 +max .*\n +worst seconds \\(p99 / max ms\\): 0 s: [0-9.]+ / [0-9.]+\n.*memory per entry: [0-9.]+ B.*http\\+metrics +median +[0-9.]+ ms.*plotted")
add_test(NAME hexapod_sweep.smoke COMMAND ${PROJECT_SOURCE_DIR}/bench/hexapod_sweep.sh 1 1)
set_tests_properties(hexapod_sweep.smoke PROPERTIES
  ENVIRONMENT CCBETA_BUILD_DIR=${PROJECT_BINARY_DIR}
  PASS_REGULAR_EXPRESSION "all three learned bit for bit alike")
# The cluster figures (bench/cluster_bench.sh: alone, and two nodes with
# replication off, async, sync; a failover of three), briefly: every
# configuration runs and is measured (the failover run streams for 10 s).
add_test(NAME cluster_bench.smoke
         COMMAND ${PROJECT_SOURCE_DIR}/bench/cluster_bench.sh ${PROJECT_BINARY_DIR} 0.3 1)
set_tests_properties(cluster_bench.smoke PROPERTIES
  TIMEOUT 300
  PASS_REGULAR_EXPRESSION
  "alone +[0-9]+\n +cluster, replication off +[0-9]+ +\\([0-9]+% of alone\\)\n +cluster, replication async +[0-9]+ +\\([0-9]+% of alone\\)\n +cluster, replication sync +[0-9]+ +\\([0-9]+% of alone\\)\n.*\nfailover, the primary SIGKILLed mid-stream[^\n]*each run: [0-9.]+ \n +median [0-9.]+ s")
