# The small platform pieces every side uses. Abseil and libsystemd only: no
# gRPC, no SQLite, nothing else of ours.
#
# Header-only: status macros, backoff.
add_library(ccbeta_base INTERFACE)
target_include_directories(ccbeta_base INTERFACE ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_base INTERFACE absl::status absl::statusor absl::time)

# What a program that runs as a system service needs: flag parsing that
# exits 2 on bad configuration, and sd_notify.
add_library(ccbeta_service_main systemd_notify.cc service_flags.cc)
target_link_libraries(ccbeta_service_main PUBLIC ccbeta_base
                      PRIVATE PkgConfig::SYSTEMD absl::strings absl::flags_parse)
ccbeta_warnings(ccbeta_service_main)
