# Persistence: the one SQLite wrapper, the estimator store and the group
# committer. Only sqlite.cc includes sqlite3.h.
add_library(ccbeta_store
  sqlite.cc
  database_lock.cc
  backup.cc
  estimator_store.cc
  group_committer.cc
)
target_include_directories(ccbeta_store PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(ccbeta_store
  PUBLIC ccbeta_core absl::status absl::statusor absl::time absl::synchronization
  PRIVATE SQLite::SQLite3 absl::strings)
ccbeta_warnings(ccbeta_store)
