#include "server/store/backup.h"

#include <fcntl.h>
#include <linux/fs.h>
#include <stdio.h>
#include <sys/sendfile.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <memory>
#include <random>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "base/utf8.h"
#include "server/store/sqlite.h"

namespace ccbeta::store {
namespace {

// A descriptor closed when it goes.
class Fd {
 public:
  explicit Fd(int fd = -1) : fd_(fd) {}
  Fd(Fd&& other) noexcept : fd_(other.fd_) { other.fd_ = -1; }
  Fd& operator=(Fd&& other) noexcept {
    std::swap(fd_, other.fd_);
    return *this;
  }
  ~Fd() {
    if (fd_ >= 0) ::close(fd_);
  }
  int get() const { return fd_; }
  bool ok() const { return fd_ >= 0; }

 private:
  int fd_;
};

absl::Status Errno(absl::string_view what, int error) {
  const std::string message = absl::StrCat(what, ": ", std::strerror(error));
  if (error == ENOSPC || error == EDQUOT) return absl::ResourceExhaustedError(message);
  return absl::InternalError(message);
}

// Only this user can add, remove or rename entries in the folder `fd`.
bool OnlyMineToChange(int fd) {
  struct stat st;
  return ::fstat(fd, &st) == 0 && st.st_uid == ::geteuid() && (st.st_mode & (S_IWGRP | S_IWOTH)) == 0;
}

std::string RandomSuffix() {
  std::random_device device;
  return absl::StrCat(absl::Hex(device(), absl::kZeroPad8), absl::Hex(device(), absl::kZeroPad8));
}

// A fresh folder of mode 0700 inside `parent` (at `parent_path`), removed
// with whatever SQLite left in it when it goes.
class PrivateFolder {
 public:
  static absl::StatusOr<std::unique_ptr<PrivateFolder>> Make(int parent,
                                                             const std::string& parent_path) {
    const std::string name = ".ccbeta-backup-" + RandomSuffix();
    if (::mkdirat(parent, name.c_str(), 0700) != 0) {
      return Errno(absl::StrCat("cannot make a folder in ", parent_path), errno);
    }
    Fd fd(::openat(parent, name.c_str(), O_DIRECTORY | O_NOFOLLOW | O_CLOEXEC));
    if (!fd.ok()) {
      const int error = errno;
      ::unlinkat(parent, name.c_str(), AT_REMOVEDIR);
      return Errno("cannot open the backup's private folder", error);
    }
    return std::unique_ptr<PrivateFolder>(
        new PrivateFolder(parent, name, std::move(fd), parent_path + "/" + name));
  }
  ~PrivateFolder() {
    for (const char* f : {"backup.db", "backup.db-journal"}) ::unlinkat(fd_.get(), f, 0);
    ::unlinkat(parent_, name_.c_str(), AT_REMOVEDIR);
  }
  int fd() const { return fd_.get(); }
  std::string file() const { return path_ + "/backup.db"; }

 private:
  PrivateFolder(int parent, std::string name, Fd fd, std::string path)
      : parent_(parent), name_(std::move(name)), fd_(std::move(fd)), path_(std::move(path)) {}
  int parent_;
  std::string name_;
  Fd fd_;
  std::string path_;
};

// Copies `from` into a new file `name` in `folder` (never overwriting) and
// syncs it.
absl::Status CopyInto(int from, int folder, const std::string& name) {
  Fd to(::openat(folder, name.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_NOFOLLOW | O_CLOEXEC, 0644));
  if (!to.ok()) {
    if (errno == EEXIST) {
      return absl::AlreadyExistsError(
          absl::StrCat("backup ", name, " exists; backups are never overwritten"));
    }
    return Errno(absl::StrCat("cannot create backup ", name), errno);
  }
  struct stat st;
  if (::fstat(from, &st) != 0) return Errno("stat of the copy", errno);
  off_t offset = 0;
  while (offset < st.st_size) {
    const ssize_t n = ::sendfile(to.get(), from, &offset, static_cast<size_t>(st.st_size - offset));
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      const int error = n < 0 ? errno : EIO;
      ::unlinkat(folder, name.c_str(), 0);
      return Errno(absl::StrCat("writing backup ", name), error);
    }
  }
  if (::fsync(to.get()) != 0) {
    const int error = errno;
    ::unlinkat(folder, name.c_str(), 0);
    return Errno(absl::StrCat("syncing backup ", name), error);
  }
  return absl::OkStatus();
}

}  // namespace

absl::Status CheckBackupName(const std::string& relative) {
  if (relative.empty()) return absl::InvalidArgumentError("backup path is empty");
  if (relative.size() > kMaxBackupPathBytes) {
    return absl::InvalidArgumentError(absl::StrCat("backup path is ", relative.size(),
                                                   " bytes; at most ", kMaxBackupPathBytes));
  }
  for (unsigned char c : relative) {
    if (c < 0x20 || c == 0x7f) {
      return absl::InvalidArgumentError(
          "backup path holds a NUL or another control character");
    }
  }
  if (!IsUtf8(relative)) return absl::InvalidArgumentError("backup path is not UTF-8");
  if (relative.front() == '/') {
    return absl::InvalidArgumentError("backup path must be relative to the backup folder");
  }
  for (absl::string_view part : absl::StrSplit(relative, '/')) {
    if (part.empty() || part == ".") {
      return absl::InvalidArgumentError("backup path has an empty or \".\" component");
    }
    if (part == "..") {
      return absl::InvalidArgumentError("backup path must not leave the backup folder (\"..\")");
    }
    if (part.size() > 255) {
      return absl::InvalidArgumentError("a component of the backup path is over 255 bytes");
    }
  }
  return absl::OkStatus();
}

absl::StatusOr<uint64_t> BackupDatabase(const std::string& db_path, const std::string& backup_dir,
                                        const std::string& relative) {
  if (backup_dir.empty()) {
    return absl::FailedPreconditionError("this server has no --backup_dir: Backup is disabled");
  }
  if (absl::Status s = CheckBackupName(relative); !s.ok()) return s;
  // The backup folder itself is the operator's choice (it may be a link);
  // below it, nothing is followed.
  Fd folder(::open(backup_dir.c_str(), O_DIRECTORY | O_CLOEXEC));
  if (!folder.ok()) {
    return absl::FailedPreconditionError(
        absl::StrCat("backup folder ", backup_dir, " is not usable: ", std::strerror(errno)));
  }
  bool private_path = OnlyMineToChange(folder.get());
  std::vector<std::string> parts = absl::StrSplit(relative, '/');
  const std::string name = parts.back();
  parts.pop_back();
  std::string folder_path = backup_dir;
  for (const std::string& part : parts) {
    Fd next(::openat(folder.get(), part.c_str(), O_DIRECTORY | O_NOFOLLOW | O_CLOEXEC));
    if (!next.ok()) {
      return absl::InvalidArgumentError(
          errno == ENOENT ? "the backup path's folder does not exist"
                          : "the backup path's folders must be folders inside the backup "
                            "folder, not links or files");
    }
    folder = std::move(next);
    folder_path += "/" + part;
    private_path = private_path && OnlyMineToChange(folder.get());
  }
  struct stat st;
  if (::fstatat(folder.get(), name.c_str(), &st, AT_SYMLINK_NOFOLLOW) == 0) {
    return absl::AlreadyExistsError(
        absl::StrCat("backup ", relative, " exists; backups are never overwritten"));
  }
  // Where SQLite writes: a path no other user can redirect (see the header).
  std::string db_folder = db_path.substr(0, db_path.find_last_of('/') + 1);
  if (db_folder.empty()) db_folder = ".";
  Fd db_folder_fd;
  if (!private_path) {
    db_folder_fd = Fd(::open(db_folder.c_str(), O_DIRECTORY | O_CLOEXEC));
    if (!db_folder_fd.ok()) return Errno("cannot open the database's folder", errno);
  }
  absl::StatusOr<std::unique_ptr<PrivateFolder>> scratch =
      private_path ? PrivateFolder::Make(folder.get(), folder_path)
                   : PrivateFolder::Make(db_folder_fd.get(), db_folder);
  if (!scratch.ok()) return scratch.status();
  Database::Options options;
  options.read_only = true;
  absl::StatusOr<std::unique_ptr<Database>> source = Database::Open(db_path, options);
  if (!source.ok()) return source.status();
  absl::StatusOr<uint64_t> bytes = (*source)->BackupTo((*scratch)->file());
  if (!bytes.ok()) return bytes.status();
  if (::renameat2((*scratch)->fd(), "backup.db", folder.get(), name.c_str(), RENAME_NOREPLACE) ==
      0) {
    ::fsync(folder.get());
    return bytes;
  }
  if (errno == EEXIST) {
    return absl::AlreadyExistsError(
        absl::StrCat("backup ", relative, " exists; backups are never overwritten"));
  }
  if (errno == ENOENT) {
    return absl::InvalidArgumentError("the backup path's folder was removed meanwhile");
  }
  if (errno != EXDEV) return Errno(absl::StrCat("cannot move the backup to ", relative), errno);
  Fd copy(::openat((*scratch)->fd(), "backup.db", O_RDONLY | O_NOFOLLOW | O_CLOEXEC));
  if (!copy.ok()) return Errno("cannot reopen the copy", errno);
  if (absl::Status s = CopyInto(copy.get(), folder.get(), name); !s.ok()) return s;
  ::fsync(folder.get());
  return bytes;
}

}  // namespace ccbeta::store
