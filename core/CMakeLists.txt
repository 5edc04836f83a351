# The step-size rule core: plain C++ and absl::Status, no gRPC, no SQLite.
add_library(ccbeta_core
  step_size_rule.cc
  estimator_table.cc
  table_config.cc
  registry.cc
)
target_include_directories(ccbeta_core PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_core PUBLIC
  ccbeta_base
  absl::status
  absl::statusor
  absl::strings
  absl::span
  absl::synchronization
  absl::flat_hash_map
)
ccbeta_warnings(ccbeta_core)
# sqrt() need not set errno: without this, every sqrt in the ccBeta kernel
# carries a compare and a branch to the library call.
target_compile_options(ccbeta_core PRIVATE -fno-math-errno)

# A table as JSON, for the web API and the CLI alike (core/table_json.h).
add_library(ccbeta_table_json table_json.cc)
target_link_libraries(ccbeta_table_json PUBLIC ccbeta_core nlohmann_json::nlohmann_json)
ccbeta_warnings(ccbeta_table_json)
