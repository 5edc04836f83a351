# libFuzzer targets (docs/TESTING.md): built in the clang sanitizer build,
# where every library is compiled with -fsanitize=fuzzer-no-link, so the
# fuzzers see coverage of the code they drive. ctest runs each briefly.
if(NOT (CCBETA_SANITIZE AND CMAKE_CXX_COMPILER_ID MATCHES "Clang"))
  return()
endif()

set(CCBETA_FUZZ_SECONDS 20 CACHE STRING "how long ctest runs each fuzzer")

function(ccbeta_fuzzer name)
  add_executable(${name} ${name}.cc)
  target_link_libraries(${name} PRIVATE ${ARGN})
  target_link_options(${name} PRIVATE -fsanitize=fuzzer)
  target_compile_options(${name} PRIVATE -fsanitize=fuzzer)
  ccbeta_warnings(${name})
endfunction()

ccbeta_fuzzer(request_fuzzer ccbeta_raw_call ccbeta_proto_convert ccbeta_core)
ccbeta_fuzzer(servo_protocol_fuzzer ccbeta_robot)
ccbeta_fuzzer(text_parsers_fuzzer ccbeta_cli ccbeta_access)
ccbeta_fuzzer(rule_fuzzer ccbeta_store ccbeta_core)
ccbeta_fuzzer(placement_fuzzer ccbeta_cluster)
add_executable(request_seeds request_seeds.cc)
target_link_libraries(request_seeds PRIVATE ccbeta_proto)

foreach(name request_fuzzer servo_protocol_fuzzer text_parsers_fuzzer rule_fuzzer
             placement_fuzzer)
  set(seeder "")
  if(name STREQUAL "request_fuzzer")
    set(seeder $<TARGET_FILE:request_seeds>)
  elseif(name STREQUAL "placement_fuzzer")
    set(seeder ${CMAKE_CURRENT_SOURCE_DIR}/placement_seeds.sh)
  endif()
  add_test(NAME fuzz.${name}
           COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/run_fuzzer.sh $<TARGET_FILE:${name}>
                   ${CCBETA_FUZZ_SECONDS} ${CMAKE_CURRENT_BINARY_DIR}/corpus/${name}
                   ${CMAKE_CURRENT_SOURCE_DIR}/regressions/${name} ${seeder})
  set_tests_properties(fuzz.${name} PROPERTIES TIMEOUT 300)
endforeach()
