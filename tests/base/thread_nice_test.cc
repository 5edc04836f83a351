#include "base/thread_nice.h"

#include <sys/wait.h>
#include <unistd.h>

#include <cstdlib>

#include "gtest/gtest.h"

namespace ccbeta {
namespace {

// This runs as root (CI does; other tests need it too): the thread may set
// its nice value back.
TEST(ThreadNiceTest, RaisesTheCallingThreadsNiceValueAndSetsItBack) {
  ASSERT_EQ(::geteuid(), 0u) << "run the tests as root, as CI does";
  const id_t self = ThreadNice::CallingThread();
  const int base = ThreadNice::NiceOf(self);
  ASSERT_LE(base, 9) << "started too nice to see a change of 10";
  {
    ThreadNice nice;
    ASSERT_TRUE(nice.adjustable());
    nice.Set(10);
    EXPECT_EQ(ThreadNice::NiceOf(self), base + 10);
    EXPECT_EQ(nice.above(), 10);
    // Another thread of the process keeps its own.
    int other = -100;
    std::thread([&] { other = ThreadNice::NiceOf(ThreadNice::CallingThread()); }).join();
    EXPECT_EQ(other, base + 10);  // inherited from this thread when it started
    nice.Set(0);
    EXPECT_EQ(ThreadNice::NiceOf(self), base);
    nice.Set(10);
  }
  EXPECT_EQ(ThreadNice::NiceOf(self), base);  // set back when it goes
}

// A process that could not set the value back (an unprivileged user, with
// RLIMIT_NICE at its default of 0) never raises it: it would stay low for
// good.
TEST(ThreadNiceTest, AThreadThatCouldNotSetItBackIsLeftAsItIs) {
  ASSERT_EQ(::geteuid(), 0u) << "run the tests as root, as CI does";
  const pid_t child = ::fork();
  ASSERT_GE(child, 0);
  if (child == 0) {
    // nobody, with no way back to a lower nice value.
    if (::setresgid(65534, 65534, 65534) != 0 || ::setresuid(65534, 65534, 65534) != 0) _exit(10);
    const id_t self = ThreadNice::CallingThread();
    const int base = ThreadNice::NiceOf(self);
    ThreadNice nice;
    if (nice.adjustable()) _exit(11);
    nice.Set(10);
    if (ThreadNice::NiceOf(self) != base || nice.above() != 0) _exit(12);
    _exit(0);
  }
  int status = 0;
  ASSERT_EQ(::waitpid(child, &status, 0), child);
  ASSERT_TRUE(WIFEXITED(status));
  EXPECT_EQ(WEXITSTATUS(status), 0) << "10: cannot become nobody; 11: claimed adjustable; 12: "
                                       "raised anyway";
}

}  // namespace
}  // namespace ccbeta
