# The C++ client library: depends on the API only.
add_library(ccbeta_client client.cc)
target_include_directories(ccbeta_client PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_client PUBLIC ccbeta_proto absl::status absl::statusor
                      absl::synchronization absl::time absl::span absl::strings)
ccbeta_warnings(ccbeta_client)

# The `ccbeta` command line.
add_library(ccbeta_cli cli/cli.cc)
target_include_directories(ccbeta_cli PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_cli PUBLIC ccbeta_client PRIVATE CLI11::CLI11
                      nlohmann_json::nlohmann_json absl::str_format)
ccbeta_warnings(ccbeta_cli)

add_executable(ccbeta cli/main.cc)
target_link_libraries(ccbeta PRIVATE ccbeta_cli)
ccbeta_warnings(ccbeta)
