# Who may call what: tokens, roles and the rpc-to-role table, for the gRPC
# service and the web view alike (OpenSSL for SHA-256 and the constant-time
# compare). No gRPC, so the fuzzers and tests link it alone.
add_library(ccbeta_access access.cc)
target_include_directories(ccbeta_access PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_access PUBLIC ccbeta_core absl::status absl::statusor
                      absl::strings PRIVATE OpenSSL::Crypto)
ccbeta_warnings(ccbeta_access)
