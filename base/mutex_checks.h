// Abseil's lock-order checking, off in the programs that serve.
//
// Debian builds Abseil without NDEBUG, so every absl::Mutex acquisition is
// checked for lock-order cycles by default: a graph shared by the whole
// process under one global spin lock, and a stack trace taken for each lock
// held at the time. In ccbetad under single-update round trips that was
// visible in every thread's profile (GraphCycles::GetId, 1.2% of all
// samples, as much as SQLite and the cut together). The programs that serve
// or measure turn it off before their first thread; sanitizer builds (the
// ones the CI's second run starts for every test) keep it, so that a lock
// taken in the wrong order still aborts a test.
//
//   int main(int argc, char** argv) {
//     ccbeta::SkipMutexDeadlockChecks();
//     ...

#ifndef CCBETA_BASE_MUTEX_CHECKS_H_
#define CCBETA_BASE_MUTEX_CHECKS_H_

#include "absl/synchronization/mutex.h"

namespace ccbeta {

#if defined(__has_feature)
#if __has_feature(address_sanitizer) || __has_feature(thread_sanitizer)
#define CCBETA_SANITIZED 1
#endif
#endif
#if defined(__SANITIZE_ADDRESS__) || defined(__SANITIZE_THREAD__)
#define CCBETA_SANITIZED 1
#endif

// Before any thread starts (Abseil's rule for changing the mode).
inline void SkipMutexDeadlockChecks() {
#ifndef CCBETA_SANITIZED
  absl::SetMutexDeadlockDetectionMode(absl::OnDeadlockCycle::kIgnore);
#endif
}

}  // namespace ccbeta

#endif  // CCBETA_BASE_MUTEX_CHECKS_H_
