# The Node client (client/node): `npm test` there, its TypeScript
# declarations checked by tsc and its tests run by node's test runner,
# against real ccbetad processes of this build.
add_test(NAME node_client_test
         COMMAND npm test --silent
         WORKING_DIRECTORY ${PROJECT_SOURCE_DIR}/client/node)
set_tests_properties(node_client_test PROPERTIES
  TIMEOUT 300
  ENVIRONMENT "CCBETAD=$<TARGET_FILE:ccbetad>"
  RESOURCE_LOCK client_node_source
  FAIL_REGULAR_EXPRESSION "# (fail|cancelled|skipped|todo) [1-9]")

# npm pack, installed offline into an outside project and used there.
add_test(NAME node_pack_install
         COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/pack_test.sh ${PROJECT_SOURCE_DIR} $<TARGET_FILE:ccbetad>)
set_tests_properties(node_pack_install PROPERTIES
  PASS_REGULAR_EXPRESSION "packed, installed offline outside the repository and used"
  TIMEOUT 300)
