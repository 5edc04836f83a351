# The gRPC adapter: thin, one status converter.
# Wire messages <-> core types; also used by `ccbeta inspect`.
add_library(ccbeta_proto_convert proto_convert.cc)
target_include_directories(ccbeta_proto_convert PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_proto_convert PUBLIC ccbeta_proto ccbeta_estimator)
ccbeta_warnings(ccbeta_proto_convert)

add_library(ccbeta_service
  status_convert.cc
  estimators_service.cc
)
target_include_directories(ccbeta_service PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_service PUBLIC ccbeta_proto_convert ccbeta_store
                      absl::synchronization absl::time)
ccbeta_warnings(ccbeta_service)
