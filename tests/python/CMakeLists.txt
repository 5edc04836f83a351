# The Python client, with Debian's python3 (where python3-grpcio lives) and
# its pytest, against real ccbetad processes. An exception in a client
# thread fails the run.
function(ccbeta_pytest name file)
  add_test(NAME ${name}
           COMMAND /usr/bin/python3 -m pytest -q -p no:cacheprovider
                   -W error::pytest.PytestUnhandledThreadExceptionWarning
                   ${CMAKE_CURRENT_SOURCE_DIR}/${file})
  set_tests_properties(${name} PROPERTIES
    TIMEOUT 300
    ENVIRONMENT "PYTHONPATH=${PROJECT_BINARY_DIR}/client/python;CCBETAD=$<TARGET_FILE:ccbetad>;${ARGN}"
    DEPENDS ccbeta_python)
endfunction()
ccbeta_pytest(python_client_test test_client.py
  "CCBETA_PY_EXAMPLE=${PROJECT_SOURCE_DIR}/client/python/examples/noisy_step.py;MAKE_CERTS=${PROJECT_SOURCE_DIR}/deploy/make-certs.sh")
# And against a cluster: an etcd member and two ccbetad nodes.
ccbeta_pytest(python_cluster_test test_cluster.py)

# pip install client/python: offline, Debian's Python, used from outside.
add_test(NAME python_pip_install
         COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/pip_install_test.sh ${PROJECT_SOURCE_DIR}
                 $<TARGET_FILE:ccbetad>)
set_tests_properties(python_pip_install PROPERTIES
  PASS_REGULAR_EXPRESSION "installed offline with Debian's Python, imported and used"
  TIMEOUT 300)
