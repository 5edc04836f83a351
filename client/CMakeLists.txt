# The C++ client library: depends on the API only.
add_library(ccbeta_client client.cc rules.cc)
target_include_directories(ccbeta_client PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_client PUBLIC ccbeta_proto ccbeta_base ccbeta_version absl::status absl::statusor
                      absl::synchronization absl::time absl::span absl::strings)
ccbeta_warnings(ccbeta_client)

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
