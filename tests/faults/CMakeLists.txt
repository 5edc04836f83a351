# Fault campaigns against real ccbetad processes (docs/TESTING.md).

# SIGKILL rounds: a handful here, 50 and more by hand.
add_executable(ccbeta-crash-campaign crash_campaign.cc)
target_link_libraries(ccbeta-crash-campaign PRIVATE ccbeta_client ccbeta_store ccbeta_estimator
                      absl::flags absl::flags_parse)
add_dependencies(ccbeta-crash-campaign ccbetad)
ccbeta_warnings(ccbeta-crash-campaign)
add_test(NAME faults.crash_campaign
         COMMAND ccbeta-crash-campaign --ccbetad=$<TARGET_FILE:ccbetad> --rounds=20)
set_tests_properties(faults.crash_campaign PROPERTIES TIMEOUT 300
                     PASS_REGULAR_EXPRESSION "lost = 0, duplicated = 0, .*integrity failures = 0: ok")
