add_executable(estimator_test
  step_size_rule_test.cc
  field_rules_test.cc
  estimator_table_test.cc
  registry_test.cc
)
target_link_libraries(estimator_test PRIVATE ccbeta_core GTest::gtest_main)
ccbeta_warnings(estimator_test)
gtest_discover_tests(estimator_test)
