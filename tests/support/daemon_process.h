// A real `ccbetad` process (or any other program) for tests: a ChildProcess
// that can also wait until the server answers.

#ifndef CCBETA_TESTS_SUPPORT_DAEMON_PROCESS_H_
#define CCBETA_TESTS_SUPPORT_DAEMON_PROCESS_H_

#include <cstdlib>
#include <string>
#include <vector>

#include "absl/time/time.h"
#include "base/child_process.h"
#include "client/client.h"

namespace ccbeta::testing {

// Tests that read a process's resident memory: under AddressSanitizer, freed
// memory sits in a quarantine of up to 256 MiB that looks like growth. This
// shrinks it for the processes started from now on (ASAN_OPTIONS is
// inherited); it does nothing in other builds.
// Whether this is the AddressSanitizer build (its allocator keeps more of
// what it frees: memory bounds differ by build).
#if defined(__SANITIZE_ADDRESS__)
inline constexpr bool kAsan = true;
#elif defined(__has_feature)
inline constexpr bool kAsan = __has_feature(address_sanitizer);
#else
inline constexpr bool kAsan = false;
#endif

inline void ShrinkAsanQuarantine() {
  if (!kAsan) return;
  const char* old = std::getenv("ASAN_OPTIONS");
  std::string options = old != nullptr ? old : "";
  if (!options.empty()) options += ":";
  options += "quarantine_size_mb=1:thread_local_quarantine_size_kb=64";
  setenv("ASAN_OPTIONS", options.c_str(), 1);
}

class DaemonProcess : public ChildProcess {
 public:
  using ChildProcess::ChildProcess;

  // Polls `target` until it answers, at most `timeout` (see
  // WaitUntilServing); false also when the process exits first. `options`
  // for TLS and a token.
  bool WaitServing(const std::string& target, absl::Duration timeout,
                   const Client::Options& options = Client::Options()) {
    return WaitUntilServing(target, timeout, options, [this] { return Exited(); }).ok();
  }
};

}  // namespace ccbeta::testing

#endif  // CCBETA_TESTS_SUPPORT_DAEMON_PROCESS_H_
