#include "server/store/database_lock.h"

#include <fcntl.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <filesystem>
#include <system_error>

#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"

namespace ccbeta::store {

namespace {

// The database's one true name: symbolic links resolved (a server reached
// through a link took its own lock beside the link and served the same file
// as another). The name as given when it cannot be resolved.
std::string RealName(const std::string& db_path) {
  namespace fs = std::filesystem;
  std::error_code error;
  fs::path path = fs::absolute(db_path, error);
  if (error) return db_path;
  // A link to a database not made yet is followed too (weakly_canonical
  // stops at a name that does not exist): the server would make the file
  // at the target, and another server on the target's name must meet this
  // lock. Bounded, like the kernel's own limit on links in a row.
  for (int hops = 0; hops < 40 && fs::is_symlink(path, error); ++hops) {
    const fs::path target = fs::read_symlink(path, error);
    if (error) break;
    path = target.is_absolute() ? target : path.parent_path() / target;
  }
  const fs::path real = fs::weakly_canonical(path, error);
  return error || real.empty() ? db_path : real.string();
}

}  // namespace

absl::StatusOr<std::unique_ptr<DatabaseLock>> DatabaseLock::Acquire(const std::string& db_path) {
  // SQLite names its write-ahead log after the name it was given, so two
  // hard links to one database are two logs for one file: refused.
  struct stat st;
  if (::stat(db_path.c_str(), &st) == 0 && S_ISREG(st.st_mode) && st.st_nlink > 1) {
    return absl::FailedPreconditionError(absl::StrCat(
        db_path, " has ", st.st_nlink, " names (hard links): SQLite keeps a log beside each ",
        "name, so two servers could write one file through two logs; give it one name"));
  }
  std::string path = RealName(db_path) + ".lock";
  const int fd = ::open(path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC | O_NOFOLLOW, 0644);
  if (fd < 0) {
    return absl::FailedPreconditionError(
        absl::StrCat("cannot make the lock file ", path, ": ", std::strerror(errno)));
  }
  if (::flock(fd, LOCK_EX | LOCK_NB) != 0) {
    const int error = errno;
    char buffer[32] = {};
    const ssize_t n = ::pread(fd, buffer, sizeof buffer - 1, 0);
    ::close(fd);
    if (error != EWOULDBLOCK) {
      return absl::FailedPreconditionError(
          absl::StrCat("cannot lock ", path, ": ", std::strerror(error)));
    }
    int64_t pid = 0;
    const bool known =
        n > 0 && absl::SimpleAtoi(absl::StripAsciiWhitespace(absl::string_view(buffer, n)), &pid);
    return absl::FailedPreconditionError(absl::StrCat(
        db_path, " is in use by another process",
        known ? absl::StrCat(" (pid ", pid, ")") : std::string(),
        ": one ccbetad per database (its lock file is ", path, ")"));
  }
  const std::string pid = absl::StrCat(::getpid(), "\n");
  if (::ftruncate(fd, 0) != 0 ||
      ::pwrite(fd, pid.data(), pid.size(), 0) != static_cast<ssize_t>(pid.size())) {
    // The lock holds without the pid; only the message naming it is lost.
  }
  return std::unique_ptr<DatabaseLock>(new DatabaseLock(std::move(path), fd));
}

DatabaseLock::~DatabaseLock() { ::close(fd_); }

}  // namespace ccbeta::store
