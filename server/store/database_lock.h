// `DatabaseLock`: one writer per database file. ccbetad holds an exclusive
// `flock` on `DB.lock` beside the database for as long as it has the
// database open, so a second ccbetad (or anything else that opens the store
// for writing) on the same file is refused at once, naming the holder,
// instead of both acknowledging updates that only one of them keeps.
//
// A lock file, whose lock names its holder: `flock` locks belong to the
// open file, vanish with the process (a SIGKILLed server leaves no stale
// lock) and do not interfere with SQLite's. The lock file is named after the
// database's real path (symbolic links resolved), so every name of it takes
// the same lock; a database with more than one hard link is refused, since
// SQLite would keep a separate log beside each name. The lock file can be
// deleted under a running server, so the database file itself is also
// claimed: an open file description lock on a byte SQLite never locks
// (database_lock.cc), which nothing but the holder's exit releases and only
// a process that may write the file can take. Its descriptor stays open as
// long as the lock: SQLite's own POSIX locks on the database are released
// when any descriptor of the file in the process closes, so a `DatabaseLock`
// must outlive every SQLite connection of this process on the file.
//
//   absl::StatusOr<std::unique_ptr<DatabaseLock>> lock =
//       DatabaseLock::Acquire("/var/lib/ccbeta/ccbeta.db");
//   // FailedPrecondition: "... is in use by another process (pid 4711) ..."

#ifndef CCBETA_SERVER_STORE_DATABASE_LOCK_H_
#define CCBETA_SERVER_STORE_DATABASE_LOCK_H_

#include <memory>
#include <string>

#include "absl/status/statusor.h"

namespace ccbeta::store {

class DatabaseLock {
 public:
  // Takes the lock for `db_path` without waiting, writing this process's
  // pid into the lock file. FailedPrecondition when another process (or
  // another `DatabaseLock` in this one) holds it, naming the holder's pid
  // as the file records it; FailedPrecondition also when the lock file
  // cannot be made (a read-only folder), with the OS's reason, and
  // PermissionDenied when the database can only be read by this process.
  static absl::StatusOr<std::unique_ptr<DatabaseLock>> Acquire(const std::string& db_path);

  DatabaseLock(const DatabaseLock&) = delete;
  DatabaseLock& operator=(const DatabaseLock&) = delete;
  ~DatabaseLock();  // releases the lock; the file stays

  const std::string& path() const { return path_; }

 private:
  DatabaseLock(std::string path, int fd, int claim)
      : path_(std::move(path)), fd_(fd), claim_(claim) {}
  std::string path_;
  int fd_;
  int claim_;  // the database file, open, with its claim
};

}  // namespace ccbeta::store

#endif  // CCBETA_SERVER_STORE_DATABASE_LOCK_H_
