add_executable(web_api_test web_api_test.cc)
target_link_libraries(web_api_test PRIVATE ccbeta_test_support ccbeta_server ccbeta_client nlohmann_json::nlohmann_json
                      GTest::gtest_main)
ccbeta_warnings(web_api_test)
gtest_discover_tests(web_api_test DISCOVERY_TIMEOUT 60)

# The page in a real browser (Debian's chromium, headless, through
# playwright-core): a real ccbetad while the hexapod learns through it. In
# the normal build only: the page's script is not instrumented, the API
# under the sanitizers is web_api_test's, and an ASan hexapod and server
# under a browser made its timing the test.
if(NOT CCBETA_SANITIZE)
add_test(NAME web_view.browser
         COMMAND node ${CMAKE_CURRENT_SOURCE_DIR}/browser_test.cjs
                 --ccbetad=$<TARGET_FILE:ccbetad> --ccbeta=$<TARGET_FILE:ccbeta>
                 --hexapod=$<TARGET_FILE:ccbeta-hexapod>
                 --dir=${CMAKE_CURRENT_BINARY_DIR}/browser
                 --screenshot=${CMAKE_CURRENT_BINARY_DIR}/web-view.png)
set_tests_properties(web_view.browser PROPERTIES
  ENVIRONMENT NODE_PATH=/usr/local/lib/ccbeta-node/node_modules
  TIMEOUT 180
  FAIL_REGULAR_EXPRESSION "FAIL ")
endif()
