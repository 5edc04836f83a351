add_executable(cli_test cli_test.cc)
target_link_libraries(cli_test PRIVATE ccbeta_test_support ccbeta_cli ccbeta_store GTest::gtest_main nlohmann_json::nlohmann_json util)
target_compile_definitions(cli_test PRIVATE CCBETAD_PATH="$<TARGET_FILE:ccbetad>"
                           CCBETA_CLI_PATH="$<TARGET_FILE:ccbeta>"
                           MAKE_CERTS="${PROJECT_SOURCE_DIR}/deploy/make-certs.sh")
add_dependencies(cli_test ccbetad ccbeta)
ccbeta_warnings(cli_test)
# One process for the suite: the tests share one ccbetad.
add_test(NAME cli_test COMMAND cli_test)
set_tests_properties(cli_test PROPERTIES TIMEOUT 300)
