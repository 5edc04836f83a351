// Exponential backoff: each delay twice the last, from `initial` up to
// `max`; Reset after a success. Not thread-safe.
//
//   Backoff backoff(absl::Milliseconds(100), absl::Seconds(2));
//   while (!Connect().ok()) absl::SleepFor(backoff.Next());  // 100, 200, 400 ms...
//   backoff.Reset();

#ifndef CCBETA_BASE_BACKOFF_H_
#define CCBETA_BASE_BACKOFF_H_

#include <algorithm>

#include "absl/time/time.h"

namespace ccbeta {

class Backoff {
 public:
  // `max` below `initial` is taken as `initial`.
  Backoff(absl::Duration initial, absl::Duration max)
      : initial_(initial), max_(std::max(initial, max)), current_(initial) {}

  // The delay to wait now; the next one is twice as long, at most max.
  absl::Duration Next() {
    const absl::Duration now = current_;
    current_ = std::min(current_ * 2, max_);
    return now;
  }
  // The delay Next would return, without moving on.
  absl::Duration current() const { return current_; }
  // Back to `initial`: after a success.
  void Reset() { current_ = initial_; }

 private:
  absl::Duration initial_, max_, current_;
};

}  // namespace ccbeta

#endif  // CCBETA_BASE_BACKOFF_H_
