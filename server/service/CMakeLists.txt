# The gRPC adapter: thin, one status converter.
add_library(ccbeta_service
  status_convert.cc
  proto_convert.cc
  estimators_service.cc
)
target_include_directories(ccbeta_service PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_service PUBLIC ccbeta_proto ccbeta_estimator ccbeta_store
                      absl::synchronization absl::time)
ccbeta_warnings(ccbeta_service)
