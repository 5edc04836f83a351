// A thread's nice value raised above its process's for work that can wait
// for the CPU, and set back for work that cannot. On Linux a thread's nice
// value is its own (setpriority with PRIO_PROCESS and a thread id).
//
// Raising it is always allowed; setting it back needs CAP_SYS_NICE or an
// RLIMIT_NICE that reaches the base (systemd's LimitNICE=). Where a thread
// of this process could not set it back, it is never raised: `Set` then
// does nothing, and the thread keeps the process's priority.
//
//   ThreadNice nice;          // on the thread it adjusts, from its value now
//   nice.Set(10);             // yields the CPU to the others when contended
//   nice.Set(0);              // back to the process's

#ifndef CCBETA_BASE_THREAD_NICE_H_
#define CCBETA_BASE_THREAD_NICE_H_

#include <errno.h>
#include <sys/resource.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <algorithm>
#include <thread>

namespace ccbeta {

class ThreadNice {
 public:
  // For the calling thread, which alone may use it.
  ThreadNice() : tid_(CallingThread()), base_(NiceOf(tid_)), adjustable_(CanSetBack(base_)) {}
  ~ThreadNice() { Set(0); }
  ThreadNice(const ThreadNice&) = delete;
  ThreadNice& operator=(const ThreadNice&) = delete;

  // The nice value `above` the base (clamped to 19).
  void Set(int above) {
    if (!adjustable_ || above == above_) return;
    if (::setpriority(PRIO_PROCESS, tid_, std::min(base_ + above, 19)) == 0) above_ = above;
  }
  int above() const { return above_; }
  bool adjustable() const { return adjustable_; }

  // The nice value of thread `tid` now (0 if it cannot be read).
  static int NiceOf(id_t tid) {
    errno = 0;
    const int nice = ::getpriority(PRIO_PROCESS, tid);
    return errno == 0 ? nice : 0;
  }
  static id_t CallingThread() { return static_cast<id_t>(::syscall(SYS_gettid)); }

 private:
  // Whether a thread of this process can raise its nice value from `base`
  // and set it back: tried on a thread of its own, which is then gone.
  static bool CanSetBack(int base) {
    if (base >= 19) return false;  // nothing to raise it to
    bool ok = false;
    std::thread([base, &ok] {
      const id_t tid = CallingThread();
      ok = ::setpriority(PRIO_PROCESS, tid, base + 1) == 0 &&
           ::setpriority(PRIO_PROCESS, tid, base) == 0;
    }).join();
    return ok;
  }

  const id_t tid_;
  const int base_;
  const bool adjustable_;
  int above_ = 0;
};

}  // namespace ccbeta

#endif  // CCBETA_BASE_THREAD_NICE_H_
