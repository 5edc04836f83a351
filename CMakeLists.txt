cmake_minimum_required(VERSION 3.20)
project(ccbeta VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "Build type" FORCE)
endif()

option(CCBETA_SANITIZE "Build everything with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(CCBETA_TSAN "Build with ThreadSanitizer (the project's code; Debian's libraries are not instrumented)" OFF)
option(CCBETA_BUILD_BENCHMARKS "Build the Google Benchmark programs" ON)
# Off: only what is shipped (the container's build stage; no GoogleTest needed).
option(CCBETA_BUILD_TESTS "Build the tests" ON)

# Every dependency is a Debian 12 package, found here once for the whole tree. Nothing is
# downloaded at build time.
find_package(absl CONFIG REQUIRED)
find_package(Eigen3 3.4 CONFIG REQUIRED)
find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)
find_package(SQLite3 REQUIRED)
if(CCBETA_BUILD_TESTS)
  find_package(GTest CONFIG REQUIRED)
endif()
find_package(CLI11 CONFIG REQUIRED)
find_package(nlohmann_json 3 CONFIG REQUIRED)
if(CCBETA_BUILD_BENCHMARKS)
  find_package(benchmark CONFIG REQUIRED)
endif()
find_package(Threads REQUIRED)
find_package(OpenSSL REQUIRED)
find_package(prometheus-cpp CONFIG REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(SYSTEMD REQUIRED IMPORTED_TARGET libsystemd)

if(CCBETA_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer
                      -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
  if(CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    # Coverage for the libFuzzer targets in tests/fuzz (no fuzzer runtime).
    add_compile_options(-fsanitize=fuzzer-no-link)
  endif()
endif()

if(CCBETA_TSAN)
  add_compile_options(-fsanitize=thread -fno-omit-frame-pointer)
  add_link_options(-fsanitize=thread)
endif()

# Debian's hardening for the programs it ships (dpkg-buildflags): checked
# buffer functions where optimised, a stack protector, and relocations
# read-only after start-up (lintian's hardening tags).
if(NOT CCBETA_SANITIZE AND NOT CCBETA_TSAN)
  add_compile_definitions($<$<NOT:$<CONFIG:Debug>>:_FORTIFY_SOURCE=2>)
  add_compile_options(-fstack-protector-strong)
  add_link_options(-Wl,-z,relro -Wl,-z,now)
endif()

# Warnings as errors on project code only (dependencies' headers are system headers).
function(ccbeta_warnings target)
  target_compile_options(${target} PRIVATE -Wall -Wextra -Werror)
  if(CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    # Locking annotations (ABSL_GUARDED_BY and friends) are checked in the clang
    # build; -beta adds the lock order (ABSL_ACQUIRED_AFTER).
    target_compile_options(${target} PRIVATE -Wthread-safety -Wthread-safety-beta)
  endif()
endfunction()

# Installed files belong to the package "ccbeta" (the programs, units and
# docs) unless they say otherwise: "dev" (the C++ SDK: ccbeta-dev) and
# "python" (python3-ccbeta). deploy/CMakeLists.txt makes the packages.
set(CMAKE_INSTALL_DEFAULT_COMPONENT_NAME ccbeta)

enable_testing()
include(GoogleTest)

add_subdirectory(proto)
add_subdirectory(base)
add_subdirectory(core)
add_subdirectory(server)
add_subdirectory(client)
add_subdirectory(sim)
add_subdirectory(robot)
if(CCBETA_BUILD_BENCHMARKS)
  add_subdirectory(bench)
endif()
if(CCBETA_BUILD_TESTS)
  add_subdirectory(tests)
endif()
add_subdirectory(deploy)
