# docs/API.md's examples: the tabular Q-learning agent in C++, Python and
# Node (the same program and generator, so the same run), each against a
# fresh ccbetad, and every complete snippet of docs/API.md run as written.
set(with_ccbetad ${CMAKE_CURRENT_SOURCE_DIR}/with_ccbetad.sh $<TARGET_FILE:ccbetad>)
set(learned "300 episodes, 3281 updates\nV\\(0\\) = 0.4305 \\(exactly 0.4305 when learned\\)\ngreedy policy: >>>>>>>>>, 9 steps to the goal")
add_test(NAME example.qlearning.cpp
         COMMAND ${with_ccbetad} $<TARGET_FILE:ccbeta-example-qlearning> @TARGET@)
add_test(NAME example.qlearning.python
         COMMAND ${with_ccbetad} /usr/bin/python3
                 ${PROJECT_SOURCE_DIR}/client/python/examples/qlearning.py --target @TARGET@)
set_tests_properties(example.qlearning.python PROPERTIES
  ENVIRONMENT "PYTHONPATH=${PROJECT_BINARY_DIR}/client/python")
add_test(NAME example.qlearning.node
         COMMAND ${with_ccbetad} node ${PROJECT_SOURCE_DIR}/client/node/examples/qlearning.js
                 --target @TARGET@)
foreach(lang cpp python node)
  set_tests_properties(example.qlearning.${lang} PROPERTIES
    PASS_REGULAR_EXPRESSION "${learned}" TIMEOUT 120)
endforeach()

add_test(NAME example.api_doc
         COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/api_doc_test.py
                 ${PROJECT_SOURCE_DIR}/docs/API.md $<TARGET_FILE:ccbetad>
                 ${PROJECT_BINARY_DIR}/client/python ${PROJECT_SOURCE_DIR}/client/node
                 ${PROJECT_SOURCE_DIR}/client/examples/qlearning.cc
                 ${PROJECT_SOURCE_DIR}/tests/deploy/sdk_project/main.cc
                 ${PROJECT_SOURCE_DIR}/sim/demo/noisy_step_demo.cc)
set_tests_properties(example.api_doc PROPERTIES
  PASS_REGULAR_EXPRESSION "every example of the guide ran" TIMEOUT 300)

# client/node/README.md's example, the same way.
add_test(NAME example.node_readme
         COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/api_doc_test.py
                 ${PROJECT_SOURCE_DIR}/client/node/README.md $<TARGET_FILE:ccbetad>
                 ${PROJECT_BINARY_DIR}/client/python ${PROJECT_SOURCE_DIR}/client/node)
set_tests_properties(example.node_readme PROPERTIES
  ENVIRONMENT "CCBETA_DOC_LEAST=js=1"
  PASS_REGULAR_EXPRESSION "every example of the guide ran" TIMEOUT 120)
