// An LD_PRELOAD shim for the disk-fault test: while the file named by
// $CCBETA_FAIL_FSYNC_FLAG exists, fsync and fdatasync fail with EIO, as a
// dying disk's would. Otherwise they are the real calls.

#include <dlfcn.h>
#include <errno.h>
#include <stdlib.h>
#include <unistd.h>

namespace {

bool Failing() {
  const char* flag = getenv("CCBETA_FAIL_FSYNC_FLAG");
  return flag != nullptr && access(flag, F_OK) == 0;
}

template <class F>
F Real(const char* name) {
  return reinterpret_cast<F>(dlsym(RTLD_NEXT, name));
}

}  // namespace

extern "C" int fsync(int fd) {
  if (Failing()) {
    errno = EIO;
    return -1;
  }
  static auto real = Real<int (*)(int)>("fsync");
  return real(fd);
}

extern "C" int fdatasync(int fd) {
  if (Failing()) {
    errno = EIO;
    return -1;
  }
  static auto real = Real<int (*)(int)>("fdatasync");
  return real(fd);
}
