# The robot bridge: hardware behind small interfaces (bytes, servo board,
# mouse) and the control loop that runs the learners against ccbetad. The
# fake robot to test it against is a simulator: sim/fakebot.
add_library(ccbeta_bridge
  byte_port.cc
  servo_board.cc
  bridge.cc
  bridge_metrics.cc
)
target_include_directories(ccbeta_bridge PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_bridge PUBLIC ccbeta_robot ccbeta_learners ccbeta_base absl::status absl::statusor
                      absl::strings absl::str_format absl::time absl::span
                      PRIVATE prometheus-cpp::pull prometheus-cpp::core)
ccbeta_warnings(ccbeta_bridge)

add_executable(ccbeta-bridge main.cc)
target_link_libraries(ccbeta-bridge PRIVATE ccbeta_bridge ccbeta_service_main absl::flags
                      absl::flags_parse absl::flags_usage)
ccbeta_warnings(ccbeta-bridge)
