# The deployment: unit files, and the programs' side of sd_notify.
find_program(SYSTEMD_ANALYZE systemd-analyze REQUIRED)
add_test(NAME deploy.systemd_units_verify
         COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/verify_units.sh ${PROJECT_SOURCE_DIR} ${PROJECT_BINARY_DIR})
set_tests_properties(deploy.systemd_units_verify PROPERTIES
  PASS_REGULAR_EXPRESSION "both unit files pass")

add_executable(systemd_test systemd_test.cc)
target_link_libraries(systemd_test PRIVATE ccbeta_test_support ccbeta_client GTest::gtest_main)
target_compile_definitions(systemd_test PRIVATE CCBETA_BIN_DIR="${PROJECT_BINARY_DIR}")
add_dependencies(systemd_test ccbetad ccbeta-bridge)
ccbeta_warnings(systemd_test)
gtest_discover_tests(systemd_test DISCOVERY_TIMEOUT 60)

add_test(NAME deploy.install COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/install_test.sh ${PROJECT_BINARY_DIR})
set_tests_properties(deploy.install PROPERTIES PASS_REGULAR_EXPRESSION "installed and reinstalled correctly")

# The C++ SDK, installed and used from outside. The sanitizer build's
# archives need its runtime in the user's link too: that build does not
# install them for users, and runs this test only in the normal build.
if(NOT CCBETA_SANITIZE)
  add_test(NAME deploy.cpp_sdk
           COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/sdk_test.sh ${PROJECT_SOURCE_DIR} ${PROJECT_BINARY_DIR})
  set_tests_properties(deploy.cpp_sdk PROPERTIES
    PASS_REGULAR_EXPRESSION "built against the installed package \\(CMake and pkg-config\\) and ran"
    TIMEOUT 600)
endif()

# The installed size: 4,040 KiB measured for the normal build (67 MB
# before stripping), 101,476 KiB for the sanitizer build's larger programs,
# 128,131 KiB once ccbetad carried etcd's stubs (cluster mode, issue 21),
# 150,250 KiB with failover and moves (session 23's CI: past the 150,000
# bound by 250 KiB; the normal build stays within its 8,000).
if(CCBETA_SANITIZE)
  set(max_installed_kib 175000)
else()
  set(max_installed_kib 8000)
endif()
add_test(NAME deploy.debian_package
         COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/package_test.sh ${PROJECT_BINARY_DIR} ${max_installed_kib})
set_tests_properties(deploy.debian_package PROPERTIES PASS_REGULAR_EXPRESSION "are complete, lintian-clean, installed, used and purged"
                     TIMEOUT 300)

# The cluster's deployment files (deploy/cluster/), offline: the manifests'
# structure, and every flag they give one ccbetad (and etcd) takes.
add_test(NAME deploy.cluster_manifests
         COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/cluster_manifests_test.py
                 $<TARGET_FILE:ccbetad>)

# deploy/cluster-demo.sh as a user runs it: a 3-member etcd, three nodes,
# four hexapods, a node killed mid-way (about 20 s).
add_test(NAME deploy.cluster_demo
         COMMAND ${PROJECT_SOURCE_DIR}/deploy/cluster-demo.sh ${PROJECT_BINARY_DIR})
set_tests_properties(deploy.cluster_demo PROPERTIES TIMEOUT 300 PASS_REGULAR_EXPRESSION
  "killed node-[bc].*every table of node-[bc] is served by another node now.*every hexapod learned through the cluster")

# The dependency rule's check: this tree keeps it, planted bad includes fail.
add_test(NAME deploy.include_check
         COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/include_check_test.py)
add_test(NAME deploy.function_length_check
         COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/function_length_check_test.py)
