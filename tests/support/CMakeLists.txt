# What the tests share, once: a real ccbetad process (DaemonProcess), the
# in-process server fixture, HTTP GETs on loopback, a producer's last
# applied seq, a NOTIFY_SOCKET to listen on. Tests only.
add_library(ccbeta_test_support INTERFACE)
target_include_directories(ccbeta_test_support INTERFACE ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_test_support INTERFACE ccbeta_client ccbeta_base GTest::gtest)
