
add_library(ccbeta_plot plot/gnuplot.cc)
target_include_directories(ccbeta_plot PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_plot PUBLIC absl::status absl::strings)
ccbeta_warnings(ccbeta_plot)

add_library(ccbeta_paper
  paper/experiments.cc
  paper/figures.cc
  paper/ctr.cc
  paper/tracking.cc
)
target_include_directories(ccbeta_paper PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_paper PUBLIC ccbeta_core ccbeta_plot absl::str_format absl::strings)
ccbeta_warnings(ccbeta_paper)

add_executable(ccbeta-paper paper/main.cc)
target_link_libraries(ccbeta-paper PRIVATE ccbeta_paper CLI11::CLI11)
ccbeta_warnings(ccbeta-paper)

# The quick start's learner: the noisy step streamed through ccbetad.
add_executable(ccbeta-demo demo/noisy_step_demo.cc)
target_link_libraries(ccbeta-demo PRIVATE ccbeta_client CLI11::CLI11)
ccbeta_warnings(ccbeta-demo)

# The learners and their Q-table back ends (in process, or ccbetad): what
# learns, simulated robot or real.
add_library(ccbeta_learners learners/q_store.cc learners/learner.cc learners/rule_names.cc)
target_include_directories(ccbeta_learners PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_learners PUBLIC ccbeta_core ccbeta_client)
ccbeta_warnings(ccbeta_learners)

# The simulated hexapod ("Stumpy"): the robot's model with physics and a
# mouse odometer, and learning runs on it.
add_library(ccbeta_hexapod hexapod/hexapod.cc hexapod/learn.cc)
target_include_directories(ccbeta_hexapod PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_hexapod PUBLIC ccbeta_robot ccbeta_learners absl::status
                      absl::statusor absl::strings)
ccbeta_warnings(ccbeta_hexapod)

add_executable(ccbeta-hexapod hexapod/main.cc)
target_link_libraries(ccbeta-hexapod PRIVATE ccbeta_hexapod ccbeta_plot CLI11::CLI11
                      absl::str_format)
ccbeta_warnings(ccbeta-hexapod)

# The fake robot: the simulated hexapod behind the servo board's protocol on
# one pty and the mouse's bytes on another, in real time, for the bridge.
add_executable(ccbeta-fakebot fakebot/fakebot.cc)
target_link_libraries(ccbeta-fakebot PRIVATE ccbeta_robot ccbeta_hexapod ccbeta_service_main absl::flags
                      absl::flags_parse absl::flags_usage)
ccbeta_warnings(ccbeta-fakebot)
