# The web view: its JSON API (plain C++ over the registry) and the civetweb
# server that puts it on HTTP.
find_package(civetweb CONFIG REQUIRED)
add_library(ccbeta_web web_api.cc web_server.cc)
target_include_directories(ccbeta_web PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_web PUBLIC ccbeta_estimator ccbeta_access absl::strings
                      nlohmann_json::nlohmann_json PRIVATE civetweb::civetweb-cpp)
ccbeta_warnings(ccbeta_web)
