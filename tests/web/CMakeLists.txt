add_executable(web_api_test web_api_test.cc)
target_link_libraries(web_api_test PRIVATE ccbeta_server ccbeta_client nlohmann_json::nlohmann_json
                      GTest::gtest_main)
ccbeta_warnings(web_api_test)
gtest_discover_tests(web_api_test DISCOVERY_TIMEOUT 60)
