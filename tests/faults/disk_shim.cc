// An LD_PRELOAD shim for the disk-fault tests: a disk that fails on demand,
// without root (a real full tmpfs needs mount()). Three faults, each on
// while a flag file exists:
//  - $CCBETA_FAIL_FSYNC_FLAG: fsync and fdatasync fail with EIO, as a dying
//    disk's would; with $CCBETA_FAIL_FSYNC_NAME, only those of the file of
//    that name (its real path: the database, and not its write-ahead log,
//    fails only the checkpoints);
//  - $CCBETA_STALL_FSYNC_FLAG: fsync and fdatasync wait until the flag is
//    removed, as on a disk that stops answering (a slow disk at its
//    extreme), then do their work; with $CCBETA_STALL_FSYNC_NAME, only
//    those of the file of that name;
//  - $CCBETA_FULL_DISK_FLAG: the disk is full for the regular files under
//    the folder $CCBETA_FULL_DISK_DIR. As on a full filesystem, what needs a
//    new block fails with ENOSPC (a write that grows its file or fills a
//    hole, an fallocate; a write past the end fails even when it would fit
//    in the file's last block, which a real disk takes) and what rewrites
//    bytes the file already has succeeds (SQLite's WAL reused from its start after a checkpoint); a
//    truncate allocates nothing and succeeds, as it does on a full disk.
// Everything else is the real call. The writes SQLite and ccbetad make are
// covered: write, pwrite, pwrite64, writev, fallocate, posix_fallocate and
// their 64-bit names
// (nm -D libsqlite3.so.0 lists what SQLite imports: pwrite64 and write).

#include <dlfcn.h>
#include <errno.h>
#include <fcntl.h>
#include <limits.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/types.h>
#include <sys/uio.h>
#include <unistd.h>

namespace {

bool FlagSet(const char* variable) {
  const char* flag = getenv(variable);
  return flag != nullptr && access(flag, F_OK) == 0;
}

template <class F>
F Real(const char* name) {
  return reinterpret_cast<F>(dlsym(RTLD_NEXT, name));
}

// Whether `fd` is a regular file under $CCBETA_FULL_DISK_DIR (any
// spelling of it: relative, with a trailing slash, through a link).
bool UnderFullDisk(int fd) {
  const char* named = getenv("CCBETA_FULL_DISK_DIR");
  char dir[PATH_MAX];
  struct stat st;
  if (named == nullptr || realpath(named, dir) == nullptr || fstat(fd, &st) != 0 ||
      !S_ISREG(st.st_mode)) {
    return false;
  }
  char link[64], path[PATH_MAX];
  snprintf(link, sizeof link, "/proc/self/fd/%d", fd);
  const ssize_t n = readlink(link, path, sizeof path - 1);
  if (n <= 0) return false;
  path[n] = '\0';
  const size_t len = strlen(dir);
  return strncmp(path, dir, len) == 0 && (path[len] == '/' || path[len] == '\0');
}

// Whether `fd` is open on the file $`variable` names, or any file if the
// variable is not set.
bool Named(int fd, const char* variable) {
  const char* named = getenv(variable);
  if (named == nullptr) return true;
  char want[PATH_MAX], link[64], path[PATH_MAX];
  if (realpath(named, want) == nullptr) return false;
  snprintf(link, sizeof link, "/proc/self/fd/%d", fd);
  const ssize_t n = readlink(link, path, sizeof path - 1);
  if (n <= 0) return false;
  path[n] = '\0';
  return strcmp(path, want) == 0;
}

// Whether an fsync of `fd` fails now: the flag is there, and `fd` is the
// file $CCBETA_FAIL_FSYNC_NAME names, if it names one.
bool FsyncFails(int fd) {
  return FlagSet("CCBETA_FAIL_FSYNC_FLAG") && Named(fd, "CCBETA_FAIL_FSYNC_NAME");
}

// Whether, with the disk full, writing bytes [offset, end) of the file open
// on `fd` fails: it is a regular file under $CCBETA_FULL_DISK_DIR and the
// range is not all on blocks the file has (it grows the file, or fills a
// hole). Sockets, pipes, eventfds and the log are never touched. The probe
// moves the file position, and puts it back.
bool NoSpace(int fd, off_t offset, off_t end) {
  if (end <= offset || !FlagSet("CCBETA_FULL_DISK_FLAG") || !UnderFullDisk(fd)) return false;
  const off_t position = lseek(fd, 0, SEEK_CUR);
  const off_t hole = lseek(fd, offset, SEEK_HOLE);  // ENXIO past the end: a new block
  if (position >= 0) lseek(fd, position, SEEK_SET);
  return hole < 0 || hole < end;
}

// Where a write at the file position of `fd` starts (the end of the file if
// it was opened O_APPEND), without moving the position.
off_t Position(int fd) {
  const int flags = fcntl(fd, F_GETFL);
  struct stat st;
  if (flags >= 0 && (flags & O_APPEND)) return fstat(fd, &st) == 0 ? st.st_size : -1;
  return lseek(fd, 0, SEEK_CUR);
}

bool NoSpaceAtPosition(int fd, size_t count) {
  if (count == 0 || !FlagSet("CCBETA_FULL_DISK_FLAG")) return false;
  const off_t at = Position(fd);
  return at >= 0 && NoSpace(fd, at, at + static_cast<off_t>(count));
}

template <class T>
T Fail(int error) {
  errno = error;
  return static_cast<T>(-1);
}

// Waits while $CCBETA_STALL_FSYNC_FLAG exists, if `fd` is the file
// $CCBETA_STALL_FSYNC_NAME names, if it names one.
void Stall(int fd) {
  while (FlagSet("CCBETA_STALL_FSYNC_FLAG") && Named(fd, "CCBETA_STALL_FSYNC_NAME")) usleep(1000);
}

}  // namespace

extern "C" {

int fsync(int fd) {
  Stall(fd);
  if (FsyncFails(fd)) return Fail<int>(EIO);
  static auto real = Real<int (*)(int)>("fsync");
  return real(fd);
}

int fdatasync(int fd) {
  Stall(fd);
  if (FsyncFails(fd)) return Fail<int>(EIO);
  static auto real = Real<int (*)(int)>("fdatasync");
  return real(fd);
}

ssize_t write(int fd, const void* buf, size_t count) {
  if (NoSpaceAtPosition(fd, count)) return Fail<ssize_t>(ENOSPC);
  static auto real = Real<ssize_t (*)(int, const void*, size_t)>("write");
  return real(fd, buf, count);
}

ssize_t writev(int fd, const struct iovec* iov, int iovcnt) {
  size_t count = 0;
  for (int i = 0; i < iovcnt; ++i) count += iov[i].iov_len;
  if (NoSpaceAtPosition(fd, count)) return Fail<ssize_t>(ENOSPC);
  static auto real = Real<ssize_t (*)(int, const struct iovec*, int)>("writev");
  return real(fd, iov, iovcnt);
}

ssize_t pwrite(int fd, const void* buf, size_t count, off_t offset) {
  if (NoSpace(fd, offset, offset + static_cast<off_t>(count))) return Fail<ssize_t>(ENOSPC);
  static auto real = Real<ssize_t (*)(int, const void*, size_t, off_t)>("pwrite");
  return real(fd, buf, count, offset);
}

ssize_t pwrite64(int fd, const void* buf, size_t count, off64_t offset) {
  if (NoSpace(fd, offset, offset + static_cast<off64_t>(count))) return Fail<ssize_t>(ENOSPC);
  static auto real = Real<ssize_t (*)(int, const void*, size_t, off64_t)>("pwrite64");
  return real(fd, buf, count, offset);
}

int fallocate(int fd, int mode, off_t offset, off_t len) {
  if (NoSpace(fd, offset, offset + len)) return Fail<int>(ENOSPC);
  static auto real = Real<int (*)(int, int, off_t, off_t)>("fallocate");
  return real(fd, mode, offset, len);
}

// posix_fallocate returns the error instead of setting errno.
int posix_fallocate(int fd, off_t offset, off_t len) {
  if (NoSpace(fd, offset, offset + len)) return ENOSPC;
  static auto real = Real<int (*)(int, off_t, off_t)>("posix_fallocate");
  return real(fd, offset, len);
}

int fallocate64(int fd, int mode, off64_t offset, off64_t len) {
  if (NoSpace(fd, offset, offset + len)) return Fail<int>(ENOSPC);
  static auto real = Real<int (*)(int, int, off64_t, off64_t)>("fallocate64");
  return real(fd, mode, offset, len);
}

int posix_fallocate64(int fd, off64_t offset, off64_t len) {
  if (NoSpace(fd, offset, offset + len)) return ENOSPC;
  static auto real = Real<int (*)(int, off64_t, off64_t)>("posix_fallocate64");
  return real(fd, offset, len);
}

}  // extern "C"
