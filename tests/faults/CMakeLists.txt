# Fault campaigns against real ccbetad processes (docs/TESTING.md).

# SIGKILL rounds: a handful here, 50 and more by hand.
add_executable(ccbeta-crash-campaign crash_campaign.cc)
target_link_libraries(ccbeta-crash-campaign PRIVATE ccbeta_test_support ccbeta_client ccbeta_store ccbeta_core
                      absl::flags absl::flags_parse)
add_dependencies(ccbeta-crash-campaign ccbetad)
ccbeta_warnings(ccbeta-crash-campaign)
add_test(NAME faults.crash_campaign
         COMMAND ccbeta-crash-campaign --ccbetad=$<TARGET_FILE:ccbetad> --rounds=20)
set_tests_properties(faults.crash_campaign PROPERTIES TIMEOUT 300
                     PASS_REGULAR_EXPRESSION "lost = 0, duplicated = 0, .*integrity failures = 0: ok")

# Clients that stop reading, vanish mid-batch, or come and go by the thousand.
add_executable(fault_client fault_client.cc)
target_link_libraries(fault_client PRIVATE ccbeta_client absl::flags absl::flags_parse)
ccbeta_warnings(fault_client)

add_executable(client_faults_test client_faults_test.cc)
target_link_libraries(client_faults_test PRIVATE ccbeta_test_support ccbeta_client GTest::gtest_main)
target_compile_definitions(client_faults_test PRIVATE CCBETAD_PATH="$<TARGET_FILE:ccbetad>"
                           FAULT_CLIENT_PATH="$<TARGET_FILE:fault_client>")
add_dependencies(client_faults_test ccbetad fault_client)
ccbeta_warnings(client_faults_test)
gtest_discover_tests(client_faults_test DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 300)

# The bad-input table and the database files refused at start-up.
add_executable(bad_input_test bad_input_test.cc)
target_link_libraries(bad_input_test PRIVATE ccbeta_test_support ccbeta_server ccbeta_client GTest::gtest_main)
ccbeta_warnings(bad_input_test)
gtest_discover_tests(bad_input_test DISCOVERY_TIMEOUT 60)

# Disk faults: a full filesystem, both a real one (a small tmpfs, mounted as
# root) and one simulated by disk_shim (preloaded into ccbetad), which also
# makes fsyncs fail.
add_library(disk_shim MODULE disk_shim.cc)
target_link_libraries(disk_shim PRIVATE ${CMAKE_DL_LIBS})
# Preloaded into any ccbetad, sanitized or not: no sanitizer of its own.
target_compile_options(disk_shim PRIVATE -fno-sanitize=all)
target_link_options(disk_shim PRIVATE -fno-sanitize=all)

add_executable(disk_faults_test disk_faults_test.cc)
target_link_libraries(disk_faults_test PRIVATE ccbeta_test_support ccbeta_client ccbeta_store GTest::gtest_main)
target_compile_definitions(disk_faults_test PRIVATE CCBETAD_PATH="$<TARGET_FILE:ccbetad>"
                           CCBETA_CLI_PATH="$<TARGET_FILE:ccbeta>"
                           DISK_SHIM_PATH="$<TARGET_FILE:disk_shim>")
add_dependencies(disk_faults_test ccbetad ccbeta disk_shim)
ccbeta_warnings(disk_faults_test)
gtest_discover_tests(disk_faults_test DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 300)

# Soak: 64 streams, the server's memory flat after warm-up and no sanitizer
# report (a short run here; docs/TESTING.md for the long ones).
add_executable(ccbeta-soak soak.cc)
target_link_libraries(ccbeta-soak PRIVATE ccbeta_test_support ccbeta_client absl::flags absl::flags_parse)
add_dependencies(ccbeta-soak ccbetad)
ccbeta_warnings(ccbeta-soak)
# RSS growth after the warm-up. Normal build: measured +0.9% to +4.8% over
# 40 s. Under ASan the allocator keeps more of what is freed: measured +6.2%
# over 40 s and +6.7% over 5 minutes, with no leak at exit; allowed 20%
# there (a leak that grows steadily still fails it), and the run looks for
# sanitizer reports too.
if(CCBETA_SANITIZE)
  set(soak_growth 0.20)
else()
  set(soak_growth 0.05)
endif()
add_test(NAME faults.soak
         COMMAND ccbeta-soak --ccbetad=$<TARGET_FILE:ccbetad> --streams=64 --seconds=40
                 --max_growth=${soak_growth})
set_tests_properties(faults.soak PROPERTIES TIMEOUT 300
                     PASS_REGULAR_EXPRESSION "sanitizer reports: none; ccbetad exit 0: ok")

# Issue 17: hostile input and operator mistakes against real ccbetad
# processes (a second server on a database or an address, bad configuration).
add_executable(hostile_input_test hostile_input_test.cc)
target_link_libraries(hostile_input_test PRIVATE ccbeta_test_support ccbeta_client ccbeta_store GTest::gtest_main)
target_compile_definitions(hostile_input_test PRIVATE CCBETAD_PATH="$<TARGET_FILE:ccbetad>"
                           H2_FLOOD_PATH="${CMAKE_CURRENT_SOURCE_DIR}/h2_flood.py")
add_dependencies(hostile_input_test ccbetad)
ccbeta_warnings(hostile_input_test)
gtest_discover_tests(hostile_input_test DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 300)
