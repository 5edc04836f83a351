#include "base/mutex_checks.h"

#include <cstdlib>

#include "gtest/gtest.h"

namespace ccbeta {
namespace {

// Two mutexes taken in both orders: Debian's Abseil reports the cycle and
// aborts, unless the checks are off.
void BothOrders() {
  absl::Mutex a, b;
  a.Lock();
  b.Lock();
  b.Unlock();
  a.Unlock();
  b.Lock();
  a.Lock();
  a.Unlock();
  b.Unlock();
}

TEST(MutexChecksDeathTest, OffInTheProgramsThatServeOnInSanitizerBuilds) {
#ifdef CCBETA_SANITIZED
  EXPECT_DEATH(
      {
        SkipMutexDeadlockChecks();
        BothOrders();
      },
      "Potential Mutex deadlock");
#else
  // Without the switch the order inversion aborts: what the checks cost is
  // real here (else this tests nothing).
  EXPECT_DEATH(BothOrders(), "Potential Mutex deadlock");
  EXPECT_EXIT(
      {
        SkipMutexDeadlockChecks();
        BothOrders();
        std::exit(0);
      },
      ::testing::ExitedWithCode(0), "");
#endif
}

}  // namespace
}  // namespace ccbeta
