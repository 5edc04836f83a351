# The gRPC adapter: thin, one status converter.
# Wire messages <-> core types; also used by `ccbeta inspect`.
add_library(ccbeta_proto_convert proto_convert.cc)
target_include_directories(ccbeta_proto_convert PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_proto_convert PUBLIC ccbeta_proto ccbeta_core)
ccbeta_warnings(ccbeta_proto_convert)

# Statuses and the raw calls' parsing (raw_call.h); the request fuzzer
# links it alone.
add_library(ccbeta_raw_call status_convert.cc raw_call.cc)
target_include_directories(ccbeta_raw_call PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_raw_call PUBLIC ccbeta_proto absl::status absl::strings)
ccbeta_warnings(ccbeta_raw_call)

add_library(ccbeta_service
  estimators_service.cc
  health_service.cc
)
target_include_directories(ccbeta_service PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_service PUBLIC ccbeta_raw_call ccbeta_proto_convert ccbeta_store
                      ccbeta_access absl::synchronization absl::time PRIVATE ccbeta_version)
ccbeta_warnings(ccbeta_service)
