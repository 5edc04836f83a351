# The robot bridge: hardware behind small interfaces (bytes, servo board,
# mouse), the control loop, and the fake robot to test it against.
add_library(ccbeta_bridge
  byte_port.cc
  servo_protocol.cc
  servo_board.cc
  legs.cc
  odometer.cc
  bridge.cc
  bridge_metrics.cc
)
target_include_directories(ccbeta_bridge PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_bridge PUBLIC ccbeta_learners absl::status absl::statusor
                      absl::strings absl::str_format absl::time absl::span
                      PRIVATE prometheus-cpp::pull prometheus-cpp::core)
ccbeta_warnings(ccbeta_bridge)

add_executable(ccbeta-bridge main.cc)
target_link_libraries(ccbeta-bridge PRIVATE ccbeta_bridge ccbeta_systemd absl::flags
                      absl::flags_parse absl::flags_usage)
ccbeta_warnings(ccbeta-bridge)

add_executable(ccbeta-fakebot fakebot.cc)
target_link_libraries(ccbeta-fakebot PRIVATE ccbeta_bridge absl::flags absl::flags_parse
                      absl::flags_usage)
ccbeta_warnings(ccbeta-fakebot)
