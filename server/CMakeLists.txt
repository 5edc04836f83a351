add_subdirectory(store)
add_subdirectory(access)
add_subdirectory(service)
add_subdirectory(web)
add_subdirectory(cluster)

add_library(ccbeta_server ccbeta_server.cc metrics.cc tls_files.cc)
target_include_directories(ccbeta_server PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_server PUBLIC ccbeta_service ccbeta_web gRPC::grpc++_reflection
                      gRPC::grpcpp_channelz PRIVATE prometheus-cpp::core OpenSSL::SSL OpenSSL::Crypto)
ccbeta_warnings(ccbeta_server)

add_executable(ccbetad ccbetad.cc)
target_link_libraries(ccbetad PRIVATE ccbeta_server ccbeta_cluster ccbeta_service_main absl::flags
                      absl::flags_parse absl::flags_usage)
ccbeta_warnings(ccbetad)
