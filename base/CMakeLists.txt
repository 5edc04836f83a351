# The small platform pieces every side uses. Abseil and libsystemd only: no
# gRPC, no SQLite, nothing else of ours.
#
# Header-only: status macros, backoff, the mutex checks' switch.
add_library(ccbeta_base INTERFACE)
target_include_directories(ccbeta_base INTERFACE $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}>
                                               $<INSTALL_INTERFACE:include/ccbeta>)
target_link_libraries(ccbeta_base INTERFACE absl::status absl::statusor absl::time
                      absl::synchronization)

# What a program that runs as a system service needs: flag parsing that
# exits 2 on bad configuration, and sd_notify.
add_library(ccbeta_service_main systemd_notify.cc service_flags.cc)
target_link_libraries(ccbeta_service_main PUBLIC ccbeta_base
                      PRIVATE PkgConfig::SYSTEMD absl::strings absl::flags_parse
                      absl::flags_config ccbeta_version)
ccbeta_warnings(ccbeta_service_main)

# The version and git revision, stamped at every build (version.cmake); the
# library recompiles only when they change.
set(CCBETA_VERSION_CC ${CMAKE_CURRENT_BINARY_DIR}/version.cc)
add_custom_target(ccbeta_version_stamp
  COMMAND ${CMAKE_COMMAND} -DSOURCE_DIR=${PROJECT_SOURCE_DIR} -DVERSION=${PROJECT_VERSION}
          -DIN=${CMAKE_CURRENT_SOURCE_DIR}/version.cc.in -DOUT=${CCBETA_VERSION_CC}
          -P ${CMAKE_CURRENT_SOURCE_DIR}/version.cmake
  BYPRODUCTS ${CCBETA_VERSION_CC}
  VERBATIM)
add_library(ccbeta_version STATIC ${CCBETA_VERSION_CC})
add_dependencies(ccbeta_version ccbeta_version_stamp)
target_include_directories(ccbeta_version PUBLIC $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}>
                                                 $<INSTALL_INTERFACE:include/ccbeta>)
set_target_properties(ccbeta_version PROPERTIES POSITION_INDEPENDENT_CODE ON)
ccbeta_warnings(ccbeta_version)
