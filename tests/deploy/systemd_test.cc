// The sd_notify protocol as systemd sees it, without systemd: a datagram
// socket stands in for NOTIFY_SOCKET, and the real ccbetad must say READY=1
// once it serves, feed the watchdog while it answers its health check, and
// say STOPPING=1 on SIGTERM.

#include <stdlib.h>
#include <unistd.h>

#include <filesystem>
#include <string>

#include "gtest/gtest.h"
#include "tests/support/notify_socket.h"
#include "tests/support/daemon_process.h"

#ifndef CCBETA_BIN_DIR
#error "CCBETA_BIN_DIR must name the build tree"
#endif

namespace ccbeta {
namespace {

namespace fs = std::filesystem;

TEST(SystemdTest, CcbetadIsReadyFeedsItsWatchdogAndSaysWhenItStops) {
  const fs::path dir = fs::path(::testing::TempDir()) / ("sd_" + std::to_string(getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  testing::NotifySocket notify(dir / "notify");
  ASSERT_TRUE(notify.bound());
  setenv("NOTIFY_SOCKET", (dir / "notify").c_str(), 1);
  setenv("WATCHDOG_USEC", "300000", 1);  // 0.3 s: a WATCHDOG=1 every 0.1 s
  testing::DaemonProcess daemon(
      CCBETA_BIN_DIR "/server/ccbetad",
      {"--listen=unix:" + (dir / "sock").string(), "--db=" + (dir / "db").string()});
  ASSERT_TRUE(daemon.Start());
  unsetenv("NOTIFY_SOCKET");
  unsetenv("WATCHDOG_USEC");
  // Ready first, then fed again and again (about every 0.1 s): five feeds
  // waited for, not counted in a guessed window.
  const std::string running = notify.Collect(absl::Seconds(30), "WATCHDOG=1", 5);
  EXPECT_EQ(running.find("READY=1\nSTATUS=serving on unix:"), 0u) << running;
  EXPECT_GE(testing::NotifySocket::Count(running, "WATCHDOG=1"), 5) << running;
  daemon.Signal(SIGTERM);
  const std::string stopping = notify.Collect(absl::Seconds(30), "STOPPING=1");
  EXPECT_EQ(daemon.Wait(), 0);
  EXPECT_NE(stopping.find("STOPPING=1"), std::string::npos) << stopping;
  fs::remove_all(dir);
}

}  // namespace
}  // namespace ccbeta
