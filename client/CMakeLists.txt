# The C++ client library: depends on the API only.
add_library(ccbeta_client client.cc)
target_include_directories(ccbeta_client PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_client PUBLIC ccbeta_proto absl::status absl::statusor
                      absl::synchronization absl::time absl::span absl::strings)
ccbeta_warnings(ccbeta_client)
