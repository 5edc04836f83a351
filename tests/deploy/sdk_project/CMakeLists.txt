# A project outside the tree, as a user writes one: it finds the installed
# ccbeta package and links ccbeta::client (tests/deploy/sdk_test.sh).
cmake_minimum_required(VERSION 3.20)
project(ccbeta_sdk_user LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 17)
find_package(ccbeta 0.1 CONFIG REQUIRED)
add_executable(q_user main.cc)
target_link_libraries(q_user PRIVATE ccbeta::client)
