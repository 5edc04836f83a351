# The C++ client library: depends on the API only.
add_library(ccbeta_client client.cc rules.cc)
target_include_directories(ccbeta_client PUBLIC $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}>
                                                $<INSTALL_INTERFACE:include/ccbeta>)
target_link_libraries(ccbeta_client PUBLIC ccbeta_proto ccbeta_base ccbeta_version absl::status absl::statusor
                      absl::synchronization absl::time absl::span absl::strings)
ccbeta_warnings(ccbeta_client)

# The C++ SDK: `cmake --install` (and the .deb) put the client library, the
# generated API, their headers under include/ccbeta, a CMake package
# (find_package(ccbeta CONFIG): ccbeta::client) and a pkg-config file
# (ccbeta.pc). Static archives: the client's interface is C++ (Abseil and
# protobuf types), which has no stable ABI to version a shared library by.
include(GNUInstallDirs)
include(CMakePackageConfigHelpers)
# The SDK's libraries, CMake package and .pc file are built for one
# architecture: on Debian they go in the multiarch folder
# (lib/x86_64-linux-gnu), where pkg-config and find_package look.
if(CMAKE_LIBRARY_ARCHITECTURE)
  set(CCBETA_SDK_LIBDIR lib/${CMAKE_LIBRARY_ARCHITECTURE})
else()
  set(CCBETA_SDK_LIBDIR ${CMAKE_INSTALL_LIBDIR})
endif()
# The .pc file finds the prefix from where it is: up from LIBDIR/pkgconfig.
string(REGEX REPLACE "[^/]+" ".." CCBETA_PC_TO_PREFIX ${CCBETA_SDK_LIBDIR}/pkgconfig)
set_target_properties(ccbeta_client PROPERTIES EXPORT_NAME client)
set_target_properties(ccbeta_proto PROPERTIES EXPORT_NAME proto)
set_target_properties(ccbeta_base PROPERTIES EXPORT_NAME base)
set_target_properties(ccbeta_version PROPERTIES EXPORT_NAME version)
install(TARGETS ccbeta_client ccbeta_proto ccbeta_base ccbeta_version EXPORT ccbetaTargets
        ARCHIVE DESTINATION ${CCBETA_SDK_LIBDIR} COMPONENT dev)
# Without their debug information, as Debian ships static libraries (the
# build tree keeps it).
install(CODE "
  file(GLOB archives \"\$ENV{DESTDIR}\${CMAKE_INSTALL_PREFIX}/${CCBETA_SDK_LIBDIR}/libccbeta_*.a\")
  execute_process(COMMAND strip --strip-debug --remove-section=.comment --remove-section=.note
                          --enable-deterministic-archives \${archives} COMMAND_ERROR_IS_FATAL ANY)"
        COMPONENT dev)
install(FILES client.h rules.h DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/ccbeta/client COMPONENT dev)
install(FILES ${PROJECT_SOURCE_DIR}/base/backoff.h ${PROJECT_SOURCE_DIR}/base/version.h
        DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/ccbeta/base COMPONENT dev)
install(DIRECTORY ${PROJECT_BINARY_DIR}/proto/gen/ DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/ccbeta
        COMPONENT dev FILES_MATCHING PATTERN "*.pb.h")
install(EXPORT ccbetaTargets NAMESPACE ccbeta::
        DESTINATION ${CCBETA_SDK_LIBDIR}/cmake/ccbeta COMPONENT dev)
configure_package_config_file(sdk/ccbetaConfig.cmake.in
                              ${CMAKE_CURRENT_BINARY_DIR}/sdk/ccbetaConfig.cmake
                              INSTALL_DESTINATION ${CCBETA_SDK_LIBDIR}/cmake/ccbeta)
write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/sdk/ccbetaConfigVersion.cmake
                                 COMPATIBILITY SameMinorVersion)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/sdk/ccbetaConfig.cmake
              ${CMAKE_CURRENT_BINARY_DIR}/sdk/ccbetaConfigVersion.cmake
        DESTINATION ${CCBETA_SDK_LIBDIR}/cmake/ccbeta COMPONENT dev)
configure_file(sdk/ccbeta.pc.in ${CMAKE_CURRENT_BINARY_DIR}/sdk/ccbeta.pc @ONLY)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/sdk/ccbeta.pc
        DESTINATION ${CCBETA_SDK_LIBDIR}/pkgconfig COMPONENT dev)

# The `ccbeta` command line.
add_library(ccbeta_cli cli/cli.cc cli/table_source.cc)
target_include_directories(ccbeta_cli PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_cli PUBLIC ccbeta_client PRIVATE ccbeta_store ccbeta_proto_convert ccbeta_table_json CLI11::CLI11
                      nlohmann_json::nlohmann_json absl::str_format)
ccbeta_warnings(ccbeta_cli)

add_executable(ccbeta cli/main.cc)
target_link_libraries(ccbeta PRIVATE ccbeta_cli)
ccbeta_warnings(ccbeta)

# The Python package, assembled in the build tree: the sources beside the
# stubs protoc and grpc_python_plugin generate from the same .proto. Use it
# with PYTHONPATH=build/client/python.
find_program(GRPC_PYTHON_PLUGIN grpc_python_plugin REQUIRED)
set(py_out ${CMAKE_CURRENT_BINARY_DIR}/python)
set(py_sources python/ccbeta/__init__.py python/ccbeta/client.py)
set(py_outputs)
foreach(src ${py_sources})
  get_filename_component(name ${src} NAME)
  add_custom_command(OUTPUT ${py_out}/ccbeta/${name}
    COMMAND ${CMAKE_COMMAND} -E copy ${CMAKE_CURRENT_SOURCE_DIR}/${src} ${py_out}/ccbeta/${name}
    DEPENDS ${src} VERBATIM)
  list(APPEND py_outputs ${py_out}/ccbeta/${name})
endforeach()
add_custom_command(
  OUTPUT ${py_out}/ccbeta/v1/ccbeta_pb2.py ${py_out}/ccbeta/v1/ccbeta_pb2_grpc.py
         ${py_out}/ccbeta/v1/__init__.py
  COMMAND ${CMAKE_COMMAND} -E make_directory ${py_out}
  COMMAND protobuf::protoc --proto_path=${PROJECT_SOURCE_DIR}/proto --python_out=${py_out}
          --grpc_out=${py_out} --plugin=protoc-gen-grpc=${GRPC_PYTHON_PLUGIN}
          ${PROJECT_SOURCE_DIR}/proto/ccbeta/v1/ccbeta.proto
  COMMAND ${CMAKE_COMMAND} -E touch ${py_out}/ccbeta/v1/__init__.py
  DEPENDS ${PROJECT_SOURCE_DIR}/proto/ccbeta/v1/ccbeta.proto
  COMMENT "Generating the Python stubs" VERBATIM)
add_custom_target(ccbeta_python ALL DEPENDS ${py_outputs} ${py_out}/ccbeta/v1/ccbeta_pb2.py)

# docs/API.md's C++ example: tabular Q-learning through the service (the
# Python and Node ones are in python/examples and node/examples).
add_executable(ccbeta-example-qlearning examples/qlearning.cc)
target_link_libraries(ccbeta-example-qlearning PRIVATE ccbeta_client)
ccbeta_warnings(ccbeta-example-qlearning)
# Installed where Debian's python3 looks: /usr/lib/python3/dist-packages
# for the package (prefix /usr), PREFIX/lib/python3.N/dist-packages for
# any other prefix (/usr/local: Debian's site for local installs). Chosen at
# install time, when the prefix is known.
execute_process(COMMAND /usr/bin/python3 -c "import sys; print('python%d.%d' % sys.version_info[:2])"
                OUTPUT_VARIABLE debian_python OUTPUT_STRIP_TRAILING_WHITESPACE)
install(CODE "
  if(CMAKE_INSTALL_PREFIX STREQUAL \"/usr\")
    set(pydir /usr/lib/python3/dist-packages)
  else()
    set(pydir \"\${CMAKE_INSTALL_PREFIX}/lib/${debian_python}/dist-packages\")
  endif()
  file(INSTALL \"${py_out}/ccbeta\" DESTINATION \"\${pydir}\"
       PATTERN __pycache__ EXCLUDE)" COMPONENT python)
