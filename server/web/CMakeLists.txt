# The web view: its JSON API (plain C++ over the registry) and the HTTP
# server (GNU libmicrohttpd, event-driven) that puts it and the metrics on
# HTTP.
pkg_check_modules(MICROHTTPD REQUIRED IMPORTED_TARGET libmicrohttpd)
set(CCBETA_WEB_ASSETS index.html view.js view.css)
list(TRANSFORM CCBETA_WEB_ASSETS PREPEND ${CMAKE_CURRENT_SOURCE_DIR}/assets/ OUTPUT_VARIABLE asset_paths)
add_custom_command(
  OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/assets.cc
  COMMAND ${CMAKE_COMMAND} -DDIR=${CMAKE_CURRENT_SOURCE_DIR}/assets
          -DOUT=${CMAKE_CURRENT_BINARY_DIR}/assets.cc "-DFILES=${CCBETA_WEB_ASSETS}"
          -P ${CMAKE_CURRENT_SOURCE_DIR}/embed.cmake
  DEPENDS ${asset_paths} ${CMAKE_CURRENT_SOURCE_DIR}/embed.cmake
  COMMENT "Embedding the web view's page, script and style sheet"
  VERBATIM)
add_library(ccbeta_web web_api.cc web_server.cc http_server.cc http_listen.cc
            ${CMAKE_CURRENT_BINARY_DIR}/assets.cc)
target_include_directories(ccbeta_web PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_web PUBLIC ccbeta_core ccbeta_table_json ccbeta_access absl::strings
                      nlohmann_json::nlohmann_json PRIVATE PkgConfig::MICROHTTPD)
ccbeta_warnings(ccbeta_web)
