# The hexapod robot as its controller and its simulator both know it: the
# model (groups, reflexes, the learner's states), its legs on the servo
# board, the board's wire protocol and the mouse odometer's byte formats.
# Abseil only.
add_library(ccbeta_robot
  hexapod_model.cc
  legs.cc
  servo_protocol.cc
  odometer.cc
)
target_include_directories(ccbeta_robot PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_robot PUBLIC absl::status absl::statusor absl::strings absl::span)
ccbeta_warnings(ccbeta_robot)

add_subdirectory(bridge)
