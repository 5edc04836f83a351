#include "server/store/database_lock.h"

#include <fcntl.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstddef>
#include <cstdio>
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

// The database file's own claim, beside the lock file, which can be deleted
// under a running server (a cleaner of old files, a careless rm): a second
// server then made a new one, took it, and both wrote the file. The claim is
// an open file description lock (F_OFD_SETLK) on one byte of the database
// file that SQLite never locks (`kClaimByte`), so every name of the file
// meets it, no file operation removes it, and the kernel drops it with the
// process. Taking it needs the file open for writing: a user who may only
// read the database cannot hold it against the server. (An abstract unix
// socket named after the file's device and inode, used before, could be
// bound by any local user, and no ccbetad could then start.) The descriptor
// stays open as long as the lock: closing a descriptor of the file drops
// every POSIX lock the process holds on it, SQLite's too, so the lock goes
// only after SQLite's connections closed. A database that does not exist yet
// is made (empty, as SQLite would make it).
constexpr off_t kClaimByte = off_t{0x40000000} + 4096;  // SQLite's lock page + 4096
static_assert(kClaimByte > 0x40000000 + 511, "SQLite locks the first 512 bytes of its lock page");

absl::StatusOr<int> ClaimFile(const std::string& db_path) {
  const int fd = ::open(db_path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (fd < 0) {
    const int error = errno;
    if (error == EACCES || error == EPERM || error == EROFS) {
      return absl::PermissionDeniedError(absl::StrCat(
          db_path, " can only be read by this process (its permissions or attributes: ",
          std::strerror(error), "): the server must be able to write its database"));
    }
    return absl::FailedPreconditionError(
        absl::StrCat("cannot open the database ", db_path, ": ", std::strerror(error)));
  }
  struct stat st;
  if (::fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
    ::close(fd);
    return absl::FailedPreconditionError(absl::StrCat(db_path, " is not a regular file"));
  }
  struct flock claim = {};
  claim.l_type = F_WRLCK;
  claim.l_whence = SEEK_SET;
  claim.l_start = kClaimByte;
  claim.l_len = 1;
  if (::fcntl(fd, F_OFD_SETLK, &claim) != 0) {
    const int error = errno;
    // A ccbetad holds a write lock there. A read lock is any reader's (the
    // session 18 outsider took one as nobody on a 0644 database, and no
    // server started): the claim is then left out, DB.lock alone keeps a
    // second server away, and the log says so.
    struct flock holder = claim;
    if ((error == EAGAIN || error == EACCES) && ::fcntl(fd, F_OFD_GETLK, &holder) == 0 &&
        holder.l_type == F_RDLCK) {
      std::fprintf(stderr,
                   "ccbetad: warning: a process that may read %s holds a read lock on the byte "
                   "ccbetad claims it by (%lld): starting without that claim; the lock file "
                   "alone keeps a second server away\n",
                   db_path.c_str(), static_cast<long long>(kClaimByte));
      return fd;
    }
    ::close(fd);
    if (error != EAGAIN && error != EACCES) {
      return absl::FailedPreconditionError(
          absl::StrCat("cannot claim ", db_path, ": ", std::strerror(error)));
    }
    return absl::FailedPreconditionError(
        absl::StrCat(db_path,
                     " is in use by another process, whose lock file was deleted or replaced "
                     "under it (an OFDLCK on its inode in /proc/locks; `fuser` names the "
                     "process): one ccbetad per database"));
  }
  return fd;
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
  // Only its owner may open it: a reader's shared flock would keep every
  // server out (the session 18 outsider, as nobody, on a 0644 lock file).
  const int fd = ::open(path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC | O_NOFOLLOW, 0600);
  if (fd < 0) {
    return absl::FailedPreconditionError(
        absl::StrCat("cannot make the lock file ", path, ": ", std::strerror(errno)));
  }
  struct stat lock_st;
  if (::fstat(fd, &lock_st) == 0 && lock_st.st_uid == ::geteuid() && (lock_st.st_mode & 077) != 0) {
    ::fchmod(fd, 0600);  // made by an older ccbetad
  }
  if (::flock(fd, LOCK_EX | LOCK_NB) != 0) {
    const int error = errno;
    char buffer[32] = {};
    const ssize_t n = ::pread(fd, buffer, sizeof buffer - 1, 0);
    // A ccbetad holds it exclusively; shared locks only are someone else's.
    const bool shared_only = error == EWOULDBLOCK && ::flock(fd, LOCK_SH | LOCK_NB) == 0;
    ::close(fd);
    if (error != EWOULDBLOCK) {
      return absl::FailedPreconditionError(
          absl::StrCat("cannot lock ", path, ": ", std::strerror(error)));
    }
    if (shared_only) {
      return absl::FailedPreconditionError(
          absl::StrCat("a process that is not a ccbetad holds a shared lock on ", path,
                       ", which keeps every server from locking it (`fuser ", path, "` names it)"));
    }
    int64_t pid = 0;
    const bool known =
        n > 0 && absl::SimpleAtoi(absl::StripAsciiWhitespace(absl::string_view(buffer, n)), &pid);
    return absl::FailedPreconditionError(absl::StrCat(
        db_path, " is in use by another process",
        known ? absl::StrCat(" (pid ", pid, ")") : std::string(),
        ": one ccbetad per database (its lock file is ", path, ")"));
  }
  absl::StatusOr<int> claim = ClaimFile(db_path);
  if (!claim.ok()) {
    ::close(fd);
    return claim.status();
  }
  const std::string pid = absl::StrCat(::getpid(), "\n");
  if (::ftruncate(fd, 0) != 0 ||
      ::pwrite(fd, pid.data(), pid.size(), 0) != static_cast<ssize_t>(pid.size())) {
    // The lock holds without the pid; only the message naming it is lost.
  }
  return std::unique_ptr<DatabaseLock>(new DatabaseLock(std::move(path), fd, *claim));
}

DatabaseLock::~DatabaseLock() {
  ::close(claim_);
  ::close(fd_);
}

}  // namespace ccbeta::store
