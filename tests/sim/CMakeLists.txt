add_executable(paper_test paper_test.cc ctr_test.cc tracking_test.cc)
target_link_libraries(paper_test PRIVATE ccbeta_paper GTest::gtest_main)
ccbeta_warnings(paper_test)
gtest_discover_tests(paper_test DISCOVERY_TIMEOUT 60)

add_executable(hexapod_test hexapod_test.cc)
target_link_libraries(hexapod_test PRIVATE ccbeta_hexapod GTest::gtest_main)
ccbeta_warnings(hexapod_test)
gtest_discover_tests(hexapod_test)

add_executable(learner_test learner_test.cc)
target_link_libraries(learner_test PRIVATE ccbeta_hexapod ccbeta_server GTest::gtest_main)
ccbeta_warnings(learner_test)
gtest_discover_tests(learner_test DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 300)

# The program itself, as a user runs it: the CSV contract and argument errors.
add_test(NAME ccbeta_paper_cli.table1_csv
         COMMAND ccbeta-paper table1 --format=csv --runs 3 --seed 5)
set_tests_properties(ccbeta_paper_cli.table1_csv PROPERTIES
  PASS_REGULAR_EXPRESSION "^rule,runs,tse,tse_sd,std_dev\nccbeta,3,[0-9.e+-]+,[0-9.e+-]+,[0-9.e+-]+\n")
add_test(NAME ccbeta_paper_cli.table2_csv
         COMMAND ccbeta-paper table2 --format=csv --runs 3 --seed 5)
set_tests_properties(ccbeta_paper_cli.table2_csv PROPERTIES
  PASS_REGULAR_EXPRESSION "^rule,runs,tse,tse_sd,crossing_median,never_crossed\n.*\nreducing,3,[0-9.e+-]+,[0-9.e+-]+,,3\n")
# Argument errors: the exit code and the message (CLI11 exits 105 on a value
# its check refuses).
set(EXPECT_FAILURE ${PROJECT_SOURCE_DIR}/tests/support/expect_failure.sh)
add_test(NAME ccbeta_paper_cli.zero_runs_rejected
         COMMAND ${EXPECT_FAILURE} 105 "--runs: Value 0 not in range 1 to"
                 $<TARGET_FILE:ccbeta-paper> table1 --runs 0)
add_test(NAME ccbeta_paper_cli.bad_format_rejected
         COMMAND ${EXPECT_FAILURE} 105 "--format: xml not in [{]text,csv[}]"
                 $<TARGET_FILE:ccbeta-paper> table2 --format=xml)
add_test(NAME ccbeta_paper_cli.figure2_csv COMMAND ccbeta-paper figure2 --format=csv --runs 3)
set_tests_properties(ccbeta_paper_cli.figure2_csv PROPERTIES
  PASS_REGULAR_EXPRESSION "^estimator,n,stage,true_value,bias,variance,samples\n\"\\(A,0\\)\",1,early,")

# The hexapod program as a user runs it (in process; the server path is in
# learner_test): a short run writes its CSV and plot.
add_test(NAME ccbeta_hexapod_cli.short_run
         COMMAND ccbeta-hexapod run --learner ctrace-fv --rule fixed-0.2 --steps 500 --runs 2
                 --out ${CMAKE_CURRENT_BINARY_DIR}/hexapod_run)
set_tests_properties(ccbeta_hexapod_cli.short_run PROPERTIES
  PASS_REGULAR_EXPRESSION "ctrace-fv with fixed-0.2, 2 runs x 500 steps: mean speed [0-9.]+ cm/s.*wrote .*speed")
add_test(NAME ccbeta_hexapod_cli.bad_rule_rejected
         COMMAND ${EXPECT_FAILURE} 2 "^ccbeta-hexapod: fixed: beta must be in [(]0, 1[]], got 2$"
                 $<TARGET_FILE:ccbeta-hexapod> run --rule fixed-2 --steps 500 --runs 1
                 --out ${CMAKE_CURRENT_BINARY_DIR}/hexapod_bad)
# The figures' folder is emptied first, so that figures_csv reads this run's
# CSV, not one an earlier run left (a fixture: ctest runs short_figures
# before figures_csv even when only figures_csv is asked for).
add_test(NAME ccbeta_hexapod_cli.short_figures
         COMMAND sh -c "rm -rf \"$1\" && exec \"$0\" figures --steps 500 --runs 2 --jobs 2 --surface carpet,rough@300 --out \"$1\""
                 $<TARGET_FILE:ccbeta-hexapod> ${CMAKE_CURRENT_BINARY_DIR}/hexapod_figures)
set_tests_properties(ccbeta_hexapod_cli.short_figures PROPERTIES
  FIXTURES_SETUP hexapod_figures
  PASS_REGULAR_EXPRESSION "carpet,rough@300, in process\nlearner +rule +mean.*\nctrace-mv +fixed-0.1 .*\nctrace-mv +ccbeta .*\nctrace-fv +fixed-0.1 .*\nctrace-fv +ccbeta .*[0-9]+ batches learned")
add_test(NAME ccbeta_hexapod_cli.figures_csv
         COMMAND ${CMAKE_COMMAND} -E cat ${CMAKE_CURRENT_BINARY_DIR}/hexapod_figures/figure8.csv)
set_tests_properties(ccbeta_hexapod_cli.figures_csv PROPERTIES
  FIXTURES_REQUIRED hexapod_figures
  PASS_REGULAR_EXPRESSION "^step,fixed_0.1,ccbeta\n100,[-0-9.e]+,[-0-9.e]+\n")
add_test(NAME ccbeta_hexapod_cli.bad_schedule_rejected
         COMMAND ${EXPECT_FAILURE} 2 "surface change \"tile\" needs a step after 0, as in tile@5000"
                 $<TARGET_FILE:ccbeta-hexapod> run --surface carpet,tile --steps 500 --runs 1
                 --out ${CMAKE_CURRENT_BINARY_DIR}/hexapod_bad)
add_test(NAME ccbeta_paper_cli.tracking_csv
         COMMAND ccbeta-paper tracking --format=csv --runs 2 --tasks exp2,sine
                 --rules ccbeta,ccpersist --no-tuned)
set_tests_properties(ccbeta_paper_cli.tracking_csv PROPERTIES
  PASS_REGULAR_EXPRESSION "^task,rule,runs,tse,tse_sd,error_sd,readapt_median,jumps,never_crossed,rank,tuned_param,tuned_value,tuned_tse\nexp2,ccbeta,2,[0-9.e+-]+,[0-9.e+-]+,[0-9.e+-]+,[0-9.]+,2,0,[12],,,\nexp2,ccpersist,.*\nsine,ccpersist,2,[0-9.e+-]+,[0-9.e+-]+,[0-9.e+-]+,,0,0,[12],,,\n$")
add_test(NAME ccbeta_paper_cli.tracking_bad_rule_rejected
         COMMAND ${EXPECT_FAILURE} 2 "unknown rule \"nosuch\"; the rules are ccbeta, "
                 $<TARGET_FILE:ccbeta-paper> tracking --rules nosuch --runs 1)
