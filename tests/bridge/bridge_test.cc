// The bridge as it runs beside a robot, against the fake robot: real
// ccbetad, ccbeta-fakebot and ccbeta-bridge processes, the board and the
// mouse on real pseudo-terminals. The fault tests run the robot in real
// time, 20 times faster than the paper's (an 18 ms period for its 0.36 s),
// so a run takes seconds. The learning tests run it in lockstep (one step
// of physics per command, its mouse bytes read by the bridge's next
// period), so what is learned does not depend on the machine's load.

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <unistd.h>

#include <atomic>
#include <filesystem>
#include <fstream>
#include <regex>
#include <sstream>
#include <thread>

#include "base/version.h"
#include "client/client.h"
#include "gtest/gtest.h"
#include "tests/support/notify_socket.h"
#include "tests/support/daemon_process.h"
#include "tests/support/scrape.h"

#ifndef CCBETA_BIN_DIR
#error "CCBETA_BIN_DIR must name the build tree"
#endif

namespace ccbeta {
namespace {

namespace fs = std::filesystem;

class BridgeTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::path(::testing::TempDir()) /
           ("bridge_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    target_ = "unix:" + (dir_ / "sock").string();
    server_ = Server();
    ASSERT_TRUE(server_->Start());
    ASSERT_TRUE(server_->WaitServing(target_, absl::Seconds(30)));
    StartRobot({});
  }
  void TearDown() override {
    bridge_.reset();
    robot_.reset();
    server_.reset();
    fs::remove_all(dir_);
  }
  std::unique_ptr<testing::DaemonProcess> Server() {
    return std::make_unique<testing::DaemonProcess>(
        CCBETA_BIN_DIR "/server/ccbetad",
        std::vector<std::string>{"--listen=" + target_, "--db=" + (dir_ / "db").string()});
  }
  // (Re)starts the fake robot, with extra flags (misbehaviour).
  void StartRobot(std::vector<std::string> more) {
    // SIGTERM, so the old robot closes its terminals and removes its links;
    // any link still there is removed here. Killed (the destructor's
    // SIGKILL), it left links to its terminals, which the kernel may not
    // have removed yet: the wait below then saw the old mouse "exist", and
    // a test opened a terminal that no robot writes to.
    if (robot_ != nullptr) robot_->Stop();
    robot_.reset();
    fs::remove(dir_ / "servo");
    fs::remove(dir_ / "mouse");
    std::vector<std::string> args = {"--link_dir=" + dir_.string(), "--speedup=20", "--seed=7"};
    args.insert(args.end(), more.begin(), more.end());
    robot_ = std::make_unique<testing::DaemonProcess>(CCBETA_BIN_DIR "/sim/ccbeta-fakebot", args);
    robot_->set_output((dir_ / "fakebot.log").string());
    ASSERT_TRUE(robot_->Start());
    for (int i = 0; i < 200 && !fs::exists(dir_ / "mouse"); ++i)
      absl::SleepFor(absl::Milliseconds(10));
    ASSERT_TRUE(fs::exists(dir_ / "servo") && fs::exists(dir_ / "mouse"));
  }
  // Starts the bridge for `steps` periods of 18 ms.
  void StartBridge(int steps, int report_every, std::vector<std::string> more = {}) {
    std::vector<std::string> args = {
            "--server=" + target_, "--serial=" + (dir_ / "servo").string(),
            "--mouse=" + (dir_ / "mouse").string(), "--table=stumpy.q", "--period=18ms",
            "--steps=" + std::to_string(steps), "--report_every=" + std::to_string(report_every),
            "--server_timeout=40ms", "--board_timeout=8ms", "--seed=3"};
    args.insert(args.end(), more.begin(), more.end());
    bridge_ = std::make_unique<testing::DaemonProcess>(
        CCBETA_BIN_DIR "/robot/bridge/ccbeta-bridge", args);
    bridge_->set_output((dir_ / "bridge.log").string());
    ASSERT_TRUE(bridge_->Start());
  }
  std::string Log(const std::string& name) {
    std::ifstream in(dir_ / name);
    std::stringstream s;
    s << in.rdbuf();
    return s.str();
  }
  // Waits, up to 60 s, until ccbetad holds `n` of the bridge's returns: the
  // robot is walking and learning through the server (instead of sleeping
  // a guess of how long that takes).
  void WaitForReturns(uint64_t n) {
    auto client = Client::Connect(target_);
    uint64_t seen = 0;
    for (int i = 0; i < 3000 && seen < n; ++i) {
      absl::StatusOr<v1::Table> t = client->GetTable("stumpy.q");
      seen = t.ok() ? t->total_updates() : 0;
      if (seen < n) absl::SleepFor(absl::Milliseconds(20));
    }
    ASSERT_GE(seen, n) << Log("bridge.log");
  }
  // Waits, up to 60 s, until the log `name` holds `text`.
  void WaitForLog(const std::string& text, const std::string& name = "bridge.log") {
    for (int i = 0; i < 3000 && Log(name).find(text) == std::string::npos; ++i) {
      absl::SleepFor(absl::Milliseconds(20));
    }
    ASSERT_NE(Log(name).find(text), std::string::npos) << Log(name);
  }
  // The bridge against a fake robot in lockstep, for `steps` periods, into
  // `table`: as fast as the machine goes (a 4 ms period, missed under load
  // at no cost), and timeouts that only a dead process reaches, so that no
  // period is lost to a late answer.
  void StartLockstepBridge(int steps, const std::string& table) {
    StartBridge(steps, 100,
                {"--table=" + table, "--period=4ms", "--board_timeout=10s", "--server_timeout=60s"});
  }
  // The mouse's speeds in the bridge's progress lines, in simulated cm/s:
  // in lockstep a period is one step of 0.36 s, whatever --period says.
  std::vector<double> LockstepSpeeds() {
    const std::string log = Log("bridge.log");
    std::vector<double> speeds;
    const std::regex report("walking steps: (-?[0-9.]+) cm/s");
    for (auto it = std::sregex_iterator(log.begin(), log.end(), report);
         it != std::sregex_iterator(); ++it) {
      speeds.push_back(std::stod((*it)[1]) * 0.004 / 0.36);
    }
    return speeds;
  }
  // The bridge's closing summary: returns handed to ccbetad, last seq, durable seq.
  void Summary(uint64_t* returns, uint64_t* last, uint64_t* durable) {
    std::smatch m;
    const std::string log = Log("bridge.log");
    ASSERT_TRUE(std::regex_search(log, m,
                                  std::regex("([0-9]+) returns in [0-9]+ batches to stumpy.q "
                                             "\\(last seq ([0-9]+), durable ([0-9]+)\\)")))
        << log;
    *returns = std::stoull(m[1]);
    *last = std::stoull(m[2]);
    *durable = std::stoull(m[3]);
  }

  fs::path dir_;
  std::string target_;
  std::unique_ptr<testing::DaemonProcess> server_, robot_, bridge_;
};

TEST_F(BridgeTest, WalksAndLearnsToWalkFaster) {
  StartRobot({"--lockstep"});
  StartLockstepBridge(2000, "stumpy.q");
  ASSERT_EQ(bridge_->Wait(), 0) << Log("bridge.log");
  const std::string log = Log("bridge.log");
  // Every period walked: none lost to a fault or a timeout.
  EXPECT_NE(log.find("2000 periods, 2000 walking"), std::string::npos) << log;
  EXPECT_NE(log.find("faults: 0 ccbetad, 0 board, 0 port, 0 mouse; board retries 0"),
            std::string::npos)
      << log;
  const std::vector<double> speeds = LockstepSpeeds();
  ASSERT_EQ(speeds.size(), 20u) << log;
  // The first 100 steps start from an all-zero Q-table (the greedy choice
  // triggers both tripods, which gets nowhere: -0.005 cm/s measured); the
  // last 500 of 2000 have learned (0.485 cm/s measured; the simulator's
  // C-Trace reaches about 1 cm/s in 10,000 steps). Lockstep makes both the
  // same on every run; the margin is for a change of the learner, not noise.
  const double late = (speeds[15] + speeds[16] + speeds[17] + speeds[18] + speeds[19]) / 5;
  EXPECT_LT(speeds[0], 0.05) << log;
  EXPECT_GT(late, 0.4) << log;
  std::printf("bridge learning to walk, in lockstep: %.3f cm/s (mouse, simulated) over the first "
              "100 steps, %.3f over the last 500\n",
              speeds[0], late);
  uint64_t returns, last, durable;
  Summary(&returns, &last, &durable);
  EXPECT_EQ(last, durable);
  EXPECT_EQ(Client::Connect(target_)->GetTable("stumpy.q")->total_updates(), returns);
}

// Lockstep's promise, checked: two runs from the same seeds learn the same
// Q-table to the last bit and walk the same distance, through two fake
// robots, two bridges, the pseudo-terminals and ccbetad.
TEST_F(BridgeTest, InLockstepTwoRunsLearnTheSameTableBitForBit) {
  std::string walked[2];
  for (int run = 0; run < 2; ++run) {
    StartRobot({"--lockstep"});
    StartLockstepBridge(600, run == 0 ? "first.q" : "second.q");
    ASSERT_EQ(bridge_->Wait(), 0) << Log("bridge.log");
    robot_->Signal(SIGTERM);
    ASSERT_EQ(robot_->Wait(), 0);
    std::smatch m;
    const std::string robot_log = Log("fakebot.log");
    ASSERT_TRUE(std::regex_search(robot_log, m, std::regex("walked [0-9.]+ cm in [0-9.]+ simulated")))
        << robot_log;
    walked[run] = m[0];
  }
  EXPECT_EQ(walked[0], walked[1]);
  auto client = Client::Connect(target_);
  std::vector<uint64_t> keys(4096);
  for (uint64_t k = 0; k < keys.size(); ++k) keys[k] = k;
  absl::StatusOr<std::vector<v1::Entry>> first = client->Lookup("first.q", keys);
  absl::StatusOr<std::vector<v1::Entry>> second = client->Lookup("second.q", keys);
  ASSERT_TRUE(first.ok() && second.ok());
  int updated = 0;
  for (size_t k = 0; k < keys.size(); ++k) {
    EXPECT_EQ((*first)[k].SerializeAsString(), (*second)[k].SerializeAsString()) << "key " << k;
    updated += (*first)[k].count() > 0;
  }
  EXPECT_GT(updated, 50);  // it learned something to compare
  std::printf("two lockstep runs of 600 steps: %s s, %d entries learned, bit for bit the same\n",
              walked[0].c_str(), updated);
}

TEST_F(BridgeTest, AServerKilledMidRunLosesNoReturnAndAppliesNoneTwice) {
  StartBridge(700, 0);
  ASSERT_NO_FATAL_FAILURE(WaitForReturns(100));
  server_->Kill();
  ASSERT_NO_FATAL_FAILURE(WaitForLog("fault: ccbetad"));  // it noticed, and walks on
  server_ = Server();
  ASSERT_TRUE(server_->Start());
  ASSERT_TRUE(server_->WaitServing(target_, absl::Seconds(30)));
  ASSERT_EQ(bridge_->Wait(), 0) << Log("bridge.log");
  const std::string log = Log("bridge.log");
  EXPECT_NE(log.find("fault: ccbetad"), std::string::npos) << log;
  EXPECT_NE(log.find("ccbetad ok: every kept return applied"), std::string::npos) << log;
  uint64_t returns, last, durable;
  Summary(&returns, &last, &durable);
  EXPECT_EQ(last, durable);
  // Every return the bridge made is in the table exactly once: the table
  // counts them all, after a crash that lost what was not yet on disk.
  EXPECT_EQ(Client::Connect(target_)->GetTable("stumpy.q")->total_updates(), returns) << log;
  std::printf("bridge through a ccbetad crash: %llu returns, all applied once\n",
              static_cast<unsigned long long>(returns));
}

TEST_F(BridgeTest, ASilentBoardTripsTheWatchdogAndTheRobotRecovers) {
  StartBridge(500, 0);
  ASSERT_NO_FATAL_FAILURE(WaitForReturns(50));
  robot_->Signal(SIGUSR1);  // the board stops answering
  // Silent until the board's own watchdog puts the legs down.
  ASSERT_NO_FATAL_FAILURE(WaitForLog("watchdog: no good frame", "fakebot.log"));
  robot_->Signal(SIGUSR1);  // and answers again
  ASSERT_EQ(bridge_->Wait(), 0) << Log("bridge.log");
  const std::string log = Log("bridge.log");
  const size_t tripped = log.find("fault: servo board: watchdog");
  ASSERT_NE(tripped, std::string::npos) << log;
  EXPECT_NE(log.find("safe state", tripped), std::string::npos) << log;
  EXPECT_NE(log.find("servo board ok", tripped), std::string::npos) << log;
  // The board's own watchdog put the legs down while no frame came through.
  EXPECT_NE(Log("fakebot.log").find("watchdog: no good frame"), std::string::npos);
  uint64_t returns, last, durable;
  Summary(&returns, &last, &durable);
  EXPECT_EQ(Client::Connect(target_)->GetTable("stumpy.q")->total_updates(), returns);
}

TEST_F(BridgeTest, ARobotThatVanishesIsReopenedWhenItComesBack) {
  StartBridge(500, 0);
  ASSERT_NO_FATAL_FAILURE(WaitForReturns(50));
  robot_->Signal(SIGUSR2);  // both terminals close for a second
  ASSERT_EQ(bridge_->Wait(), 0) << Log("bridge.log");
  const std::string log = Log("bridge.log");
  const size_t lost = log.find("fault: serial port");
  ASSERT_NE(lost, std::string::npos) << log;
  EXPECT_NE(log.find("serial port ok", lost), std::string::npos) << log;
  EXPECT_NE(log.find("walking", lost), std::string::npos) << log;
}

TEST_F(BridgeTest, ALineThatDropsAndCorruptsBytesCostsRetriesNotWalking) {
  StartRobot({"--drop_rate=0.002", "--corrupt_rate=0.05"});
  StartBridge(400, 0);
  ASSERT_EQ(bridge_->Wait(), 0) << Log("bridge.log");
  const std::string log = Log("bridge.log");
  std::smatch m;
  ASSERT_TRUE(std::regex_search(
      log, m,
      std::regex(
          "([0-9]+) periods, ([0-9]+) walking.*board retries ([0-9]+), bad frames ([0-9]+)")))
      << log;
  const int periods = std::stoi(m[1]), walking = std::stoi(m[2]);
  const int retries = std::stoi(m[3]), bad = std::stoi(m[4]);
  EXPECT_GT(bad, 0) << log;               // garbled replies were caught by the checksum
  EXPECT_GE(retries, bad) << log;         // and asked for again
  EXPECT_GT(walking, periods * 8 / 10) << log;  // without stopping the robot
  std::printf("bridge on a bad line: %d of %d periods walking, %d retries, %d bad frames\n",
              walking, periods, retries, bad);
}

TEST_F(BridgeTest, TellsSystemdItIsReadyFeedsTheWatchdogAndServesMetrics) {
  testing::NotifySocket notify(dir_ / "notify");
  ASSERT_TRUE(notify.bound());
  setenv("NOTIFY_SOCKET", (dir_ / "notify").c_str(), 1);
  setenv("WATCHDOG_USEC", "300000", 1);
  StartBridge(150, 0, {"--metrics_listen=127.0.0.1:0"});
  unsetenv("NOTIFY_SOCKET");
  unsetenv("WATCHDOG_USEC");
  // Its metrics, scraped while it runs.
  std::string metrics;
  for (int i = 0; i < 100 && !(testing::Value(metrics, "ccbeta_bridge_periods_total") > 0); ++i) {
    absl::SleepFor(absl::Milliseconds(20));
    std::smatch m;
    const std::string log = Log("bridge.log");
    if (std::regex_search(log, m, std::regex("metrics on http://[^ ]+ \\(port ([0-9]+)\\)"))) {
      metrics = testing::Scrape(std::stoi(m[1]));
    }
  }
  EXPECT_GT(testing::Value(metrics, "ccbeta_bridge_periods_total"), 0) << metrics;
  EXPECT_EQ(testing::Value(metrics, "ccbeta_bridge_period_seconds"), 0.018) << metrics;
  EXPECT_GE(testing::Value(metrics, "ccbeta_bridge_faults_total{kind=\"board\"}"), 0) << metrics;
  EXPECT_GE(testing::Value(metrics, "ccbeta_bridge_period_work_seconds_count"), 1) << metrics;
  // What waits to be durable: present, and at most what was handed over
  // (16 bytes a return, the table's 8-byte name a batch, a batch at most a
  // period of 150).
  const double undurable = testing::Value(metrics, "ccbeta_bridge_undurable_batches");
  const double retained = testing::Value(metrics, "ccbeta_bridge_retained_bytes");
  const double returns = testing::Value(metrics, "ccbeta_bridge_returns_total");
  EXPECT_GE(undurable, 0) << metrics;
  EXPECT_LE(undurable, 150) << metrics;
  EXPECT_GE(retained, 0) << metrics;
  EXPECT_LE(retained, 16 * returns + 8 * 150) << metrics;
  const std::string said = notify.Collect(absl::Seconds(20), "STOPPING=1");
  ASSERT_EQ(bridge_->Wait(), 0) << Log("bridge.log");
  EXPECT_EQ(said.find("READY=1\nSTATUS=learning into stumpy.q"), 0u) << said;
  EXPECT_NE(said.find("WATCHDOG=1"), std::string::npos) << said;
  EXPECT_NE(said.find("STOPPING=1"), std::string::npos) << said;
}

// Issue 17, finding 11: pointed at devices that do not exist, the bridge
// ran in silence ("faults: 0 ccbetad, 0 board, 0 port, 0 mouse"). Now each
// is a fault logged with the OS's reason, counted, shown in its systemd
// status, and retried; and the fake robot names why it cannot make its
// terminals.
TEST_F(BridgeTest, DevicesThatDoNotExistAreFaultsWithTheirReason) {
  testing::NotifySocket notify(dir_ / "notify");
  ASSERT_TRUE(notify.bound());
  setenv("NOTIFY_SOCKET", (dir_ / "notify").c_str(), 1);
  StartBridge(60, 0, {"--serial=/missing/servo", "--mouse=/missing/mouse"});
  unsetenv("NOTIFY_SOCKET");
  const std::string said = notify.Collect(absl::Seconds(30), "STOPPING=1");
  ASSERT_EQ(bridge_->Wait(), 0) << Log("bridge.log");
  const std::string log = Log("bridge.log");
  EXPECT_NE(log.find("fault: serial port: cannot open /missing/servo: No such file or directory"),
            std::string::npos)
      << log;
  EXPECT_NE(log.find("fault: mouse: cannot open the mouse /missing/mouse: No such file or "
                     "directory"),
            std::string::npos)
      << log;
  EXPECT_NE(log.find("1 port, 1 mouse"), std::string::npos) << log;  // counted once each
  EXPECT_NE(said.find("STATUS=safe state: serial port: cannot open /missing/servo"),
            std::string::npos)
      << said;

  testing::DaemonProcess robot(CCBETA_BIN_DIR "/sim/ccbeta-fakebot",
                               {"--link_dir=/missing/dir"});
  robot.set_output((dir_ / "nodir.log").string());
  ASSERT_TRUE(robot.Start());
  EXPECT_EQ(robot.Wait(), 2);
  EXPECT_NE(Log("nodir.log").find("/missing/dir: cannot make the link /missing/dir/servo: No "
                                  "such file or directory"),
            std::string::npos)
      << Log("nodir.log");
}

// Found by the outsider review of issue 18: a --counts_per_cm of 1e300
// made the fake robot send mouse packets for ever (deaf to SIGTERM, the
// bridge unanswered); --tick=0 spun; a second robot on the folder took the
// links and, exiting, left the first with none.
TEST_F(BridgeTest, TheFakeRobotRefusesBadFlagsAndASecondRobotOnItsFolder) {
  for (const std::string bad : {"--counts_per_cm=1e300", "--counts_per_cm=nan",
                                "--counts_per_cm=0", "--tick=0", "--tick=-1s", "--watchdog=0",
                                "--vanish_for=-1s"}) {
    testing::DaemonProcess robot(CCBETA_BIN_DIR "/sim/ccbeta-fakebot",
                                 {"--link_dir=" + (dir_ / "other").string(), bad});
    robot.set_output((dir_ / "bad.log").string());
    ASSERT_TRUE(robot.Start());
    EXPECT_EQ(robot.Wait(), 2) << bad;
    EXPECT_NE(Log("bad.log").find("must be"), std::string::npos) << bad << ": " << Log("bad.log");
  }
  // --version is the project's and the git revision (it printed Abseil's
  // "Debug build" line).
  for (const char* program : {"/sim/ccbeta-fakebot", "/robot/bridge/ccbeta-bridge"}) {
    testing::DaemonProcess p(std::string(CCBETA_BIN_DIR) + program, {"--version"});
    p.set_output((dir_ / "version.log").string());
    ASSERT_TRUE(p.Start());
    EXPECT_EQ(p.Wait(), 0);
    const std::string name = fs::path(program).filename().string();
    EXPECT_EQ(Log("version.log"), VersionLine(name) + "\n");
    fs::remove(dir_ / "version.log");
  }
  const fs::path servo = fs::read_symlink(dir_ / "servo");
  testing::DaemonProcess second(CCBETA_BIN_DIR "/sim/ccbeta-fakebot",
                                {"--link_dir=" + dir_.string()});
  second.set_output((dir_ / "second.log").string());
  ASSERT_TRUE(second.Start());
  EXPECT_EQ(second.Wait(), 2);
  EXPECT_NE(Log("second.log").find("another ccbeta-fakebot uses " + dir_.string()),
            std::string::npos)
      << Log("second.log");
  EXPECT_EQ(fs::read_symlink(dir_ / "servo"), servo);  // the first robot's, still
}

// In lockstep, a step's mouse bytes are waited for until they are readable;
// another reader of the mouse's terminal takes them, and would make every
// step wait in silence. Now the robot says so, and stops waiting.
TEST_F(BridgeTest, InLockstepAnotherReaderOfTheMouseIsNamedNotWaitedForForEver) {
  StartRobot({"--lockstep"});
  std::atomic<bool> stop{false};
  std::atomic<int64_t> stolen{0};
  // The intruder is woken by the bytes' arrival (poll), as a blocking
  // reader would be, so it takes them before the robot's next look, which
  // comes 50 us later. It polled every 20 us before, and lost that race
  // often enough under AddressSanitizer on a loaded machine that in one CI
  // run the robot saw fewer than three steps' bytes go (2.4 s, where three
  // lost steps alone take 3 s).
  std::thread intruder([&] {
    const int fd = ::open((dir_ / "mouse").c_str(), O_RDONLY | O_NONBLOCK);
    ASSERT_GE(fd, 0);
    char buffer[256];
    while (!stop.load()) {
      pollfd p{fd, POLLIN, 0};
      if (::poll(&p, 1, /*timeout_ms=*/50) > 0) {
        for (ssize_t n; (n = ::read(fd, buffer, sizeof buffer)) > 0;) stolen += n;
      }
    }
    ::close(fd);
  });
  StartLockstepBridge(600, "stolen.q");  // three lost steps in 600, however the races go
  const int code = bridge_->Wait();
  stop.store(true);
  intruder.join();
  ASSERT_EQ(code, 0) << Log("bridge.log");
  const std::string robot = Log("fakebot.log");
  // The intruder read the robot's mouse (it opened the terminal a robot
  // writes to). In one CI run (ASan, under load) the robot missed no step's
  // bytes in 300: whether the intruder read nothing or only lost every race
  // is what this tells next time.
  EXPECT_GT(stolen.load(), 0) << robot;
  EXPECT_NE(robot.find("does something else read it?"), std::string::npos)
      << "the intruder read " << stolen.load() << " bytes\n"
      << robot << Log("bridge.log");
  EXPECT_NE(robot.find("No longer waiting for them: this run is not repeatable"),
            std::string::npos)
      << robot;
}

// Found by the outsider review of issue 17: a mouse path that never runs
// dry (/dev/zero) kept the control loop reading for ever; SIGTERM did
// nothing. Now it is a fault, and the run ends.
TEST_F(BridgeTest, AMouseThatNeverRunsDryIsAFaultNotAHang) {
  StartBridge(30, 0, {"--mouse=/dev/zero"});
  const absl::Time end = absl::Now() + absl::Seconds(60);
  while (!bridge_->Exited() && absl::Now() < end) absl::SleepFor(absl::Milliseconds(20));
  ASSERT_FALSE(bridge_->pid() > 0) << "still running after 60 s: " << Log("bridge.log");
  EXPECT_NE(Log("bridge.log").find("sends more than any mouse does"), std::string::npos)
      << Log("bridge.log");
}

}  // namespace
}  // namespace ccbeta
