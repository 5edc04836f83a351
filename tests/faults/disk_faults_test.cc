// Disk faults under a real ccbetad process. A full disk two ways, each test
// run on both: a small tmpfs holding the database that the test fills
// (mounting needs root: without it the test fails, as a test that cannot
// run must: a skip would leave CI green), and disk_shim.cc preloaded into
// ccbetad, which fails what needs a new block with ENOSPC while its flag
// file exists (no root needed). And fsyncs that fail (the same shim).
//
// While the disk is full the server keeps applying and answering in memory,
// but durable_seq stops, Sync is UNAVAILABLE, health is NOT_SERVING and reads
// go on; it recovers by itself when space comes back, and a crash meanwhile
// loses only what was never reported durable. A failed fsync is fatal: exit
// 3, and the restart recovers from the last commit.

#include <sys/mount.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <optional>
#include <thread>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "client/client.h"
#include "gtest/gtest.h"
#include "server/store/sqlite.h"
#include "tests/support/daemon_process.h"
#include "tests/support/last_applied.h"
#include "tests/support/notify_socket.h"

namespace ccbeta {
namespace {

namespace fs = std::filesystem;

std::string Slurp(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

constexpr uint32_t kEntries = 65536;  // 1024 chunks of 4 KiB
// The write-ahead log's file, preallocated: 64 MiB and a quarter, in frames
// of a 4 KiB page and its 24-byte header, and the log's header.
constexpr uintmax_t kPreallocatedLog = 32 + ((64 << 20) / 4120 + (64 << 20) / 4120 / 4) * 4120;

// How the disk is made full.
enum class Disk { kTmpfs, kShim };

class DiskFaultsTest : public ::testing::Test {
 protected:
  void SetUp() override {
    // (A parameterized test's name has a '/': one folder, removed whole.)
    std::string name = ::testing::UnitTest::GetInstance()->current_test_info()->name();
    std::replace(name.begin(), name.end(), '/', '_');
    dir_ = fs::path(::testing::TempDir()) / ("disk_" + std::to_string(::getpid()) + "_" + name);
    fs::remove_all(dir_);
    fs::create_directories(dir_ / "mnt");
    target_ = "unix:" + (dir_ / "sock").string();
    db_ = (dir_ / "mnt" / "ccbeta.db").string();
  }
  void TearDown() override {
    CloseStream();
    client_.reset();
    if (daemon_ != nullptr && daemon_->pid() > 0) daemon_->Kill();
    if (mounted_) umount2((dir_ / "mnt").c_str(), MNT_DETACH);
    fs::remove_all(dir_);
  }
  // A 16 MiB tmpfs for the database; false (and the test fails) if this
  // process may not mount.
  bool MountSmallDisk() {
    if (mount("tmpfs", (dir_ / "mnt").c_str(), "tmpfs", 0, "size=16m") != 0) return false;
    mounted_ = true;
    return true;
  }
  // Starts ccbetad; with `shim`, disk_shim.cc preloaded into it and these
  // variables set (only in its environment).
  void StartDaemon(std::vector<std::pair<std::string, std::string>> shim = {},
                   const std::vector<std::string>& flags = {}) {
    ASSERT_TRUE(LaunchDaemon(std::move(shim), flags));
    ASSERT_TRUE(daemon_->WaitServing(target_, absl::Seconds(30)));
    Client::Options options;
    options.timeout = absl::Seconds(5);
    client_ = Client::Connect(target_, options);
  }
  // Starts the process only: false if it could not be.
  bool LaunchDaemon(std::vector<std::pair<std::string, std::string>> shim,
                    const std::vector<std::string>& flags = {}) {
    std::vector<std::string> args = {"--listen=" + target_, "--db=" + db_};
    args.insert(args.end(), flags.begin(), flags.end());
    daemon_ = std::make_unique<testing::DaemonProcess>(CCBETAD_PATH, args);
    daemon_->set_output((dir_ / "ccbetad.log").string());
    if (!shim.empty()) {
      shim.emplace_back("LD_PRELOAD", DISK_SHIM_PATH);
      // A sanitized ccbetad wants its runtime first; the shim does not care.
      const char* asan = std::getenv("ASAN_OPTIONS");
      shim.emplace_back("ASAN_OPTIONS",
                        std::string(asan != nullptr ? asan : "") + ":verify_asan_link_order=0");
    }
    std::vector<std::pair<std::string, std::optional<std::string>>> saved;
    for (const auto& [name, value] : shim) {
      const char* was = std::getenv(name.c_str());
      saved.emplace_back(name, was != nullptr ? std::optional<std::string>(was) : std::nullopt);
      setenv(name.c_str(), value.c_str(), 1);
    }
    const bool started = daemon_->Start();
    for (auto it = saved.rbegin(); it != saved.rend(); ++it) {
      if (it->second.has_value()) {
        setenv(it->first.c_str(), it->second->c_str(), 1);
      } else {
        unsetenv(it->first.c_str());
      }
    }
    return started;
  }
  // Fills the tmpfs with a file until writes fail with ENOSPC.
  void FillTmpfs() {
    std::FILE* f = std::fopen((dir_ / "mnt" / "filler").c_str(), "wb");
    ASSERT_NE(f, nullptr);
    const std::vector<char> block(65536, 0);
    while (std::fwrite(block.data(), 1, block.size(), f) == block.size() && std::fflush(f) == 0) {
    }
    std::fclose(f);
  }

  void CloseStream() {
    if (stream_ == nullptr) return;
    context_->TryCancel();
    stream_->Finish().IgnoreError();
    stream_.reset();
    context_.reset();
  }
  // The producer's raw stream, reading each reply's durable_seq.
  void OpenStream() {
    context_ = std::make_unique<grpc::ClientContext>();
    stream_ = client_->stub()->Update(context_.get());
    v1::UpdateRequest open;
    open.mutable_open()->set_producer_id("p");
    v1::UpdateResponse opened;
    ASSERT_TRUE(stream_->Write(open) && stream_->Read(&opened));
    next_seq_ = opened.opened().last_applied_seq() + 1;
  }
  // One batch touching 256 chunks (1 MiB of pages to commit); its reply.
  v1::UpdateResponse Send() {
    v1::UpdateRequest r;
    r.mutable_batch()->set_seq(next_seq_++);
    r.mutable_batch()->set_table("t");
    for (uint64_t k = 0; k < 256; ++k) {
      r.mutable_batch()->add_keys((k * 256 + next_seq_) % kEntries);
      r.mutable_batch()->add_values(static_cast<double>(next_seq_));
    }
    v1::UpdateResponse reply;
    EXPECT_TRUE(stream_->Write(r));
    // Bare durability replies may come first.
    while (stream_->Read(&reply)) {
      max_durable_told_ = std::max(max_durable_told_, reply.durable_seq());
      if (reply.has_result()) break;
    }
    EXPECT_TRUE(reply.has_result() && reply.result().error_code() == 0);
    return reply;
  }
  bool WaitHealth(const std::string& want) {
    for (int i = 0; i < 500; ++i) {
      absl::StatusOr<std::string> h = client_->Health();
      if (h.ok() && *h == want) return true;
      absl::SleepFor(absl::Milliseconds(20));
    }
    return false;
  }
  // 2M entries, 128 MiB: the smallest table the log is preallocated for.
  static v1::Table BigTable() {
    v1::Table big;
    big.set_name("big");
    big.add_shape(uint32_t{1} << 21);
    return big;
  }
  void CreateTable() {
    v1::Table spec;
    spec.set_name("t");
    spec.add_shape(kEntries);
    ASSERT_TRUE(client_->CreateTable(spec).ok());
  }

  fs::path dir_;
  std::string target_, db_;
  bool mounted_ = false;
  std::unique_ptr<testing::DaemonProcess> daemon_;
  std::unique_ptr<Client> client_;
  std::unique_ptr<grpc::ClientContext> context_;
  std::unique_ptr<grpc::ClientReaderWriterInterface<v1::UpdateRequest, v1::UpdateResponse>> stream_;
  uint64_t next_seq_ = 1;
  uint64_t max_durable_told_ = 0;
};

// The full-disk tests, each on a real full tmpfs and on the shim's.
class FullDiskTest : public DiskFaultsTest, public ::testing::WithParamInterface<Disk> {
 protected:
  void SetUp() override {
    DiskFaultsTest::SetUp();
    if (GetParam() == Disk::kTmpfs) {
      ASSERT_TRUE(MountSmallDisk()) << "mounting a tmpfs needs root: " << std::strerror(errno);
    }
  }
  void StartDaemon() {
    if (GetParam() == Disk::kTmpfs) return DiskFaultsTest::StartDaemon();
    DiskFaultsTest::StartDaemon({{"CCBETA_FULL_DISK_FLAG", (dir_ / "disk-full").string()},
                                 {"CCBETA_FULL_DISK_DIR", fs::canonical(dir_ / "mnt").string()}});
  }
  void FillDisk() {
    if (GetParam() == Disk::kTmpfs) return FillTmpfs();
    std::ofstream(dir_ / "disk-full") << "full\n";
  }
  void FreeDisk() { fs::remove(dir_ / (GetParam() == Disk::kTmpfs ? "mnt/filler" : "disk-full")); }
};

INSTANTIATE_TEST_SUITE_P(Disks, FullDiskTest, ::testing::Values(Disk::kTmpfs, Disk::kShim),
                         [](const ::testing::TestParamInfo<Disk>& info) {
                           return info.param == Disk::kTmpfs ? "Tmpfs" : "Shim";
                         });

TEST_P(FullDiskTest, AFullDiskStopsDurabilityKeepsReadsAndRecoversByItself) {
  StartDaemon();
  CreateTable();
  OpenStream();
  Send();
  absl::StatusOr<uint64_t> durable = client_->Sync("p");
  ASSERT_TRUE(durable.ok()) << durable.status();
  ASSERT_EQ(*durable, 1u);
  const std::string dump = absl::StrCat(CCBETA_CLI_PATH, " --server=", target_,
                                        " dump t --format csv > ", dir_.string(), "/t.csv");
  ASSERT_EQ(std::system(dump.c_str()), 0);

  FillDisk();
  for (int i = 0; i < 10; ++i) Send();  // applied in memory, answered
  ASSERT_TRUE(WaitHealth("NOT_SERVING")) << "health did not notice the full disk";
  for (int i = 0; i < 5; ++i) Send();
  EXPECT_EQ(max_durable_told_, 1u) << "a reply reported durable what is not on disk";
  EXPECT_EQ(client_->Sync("p").status().code(), absl::StatusCode::kUnavailable);
  // Reads go on, and show what was applied.
  absl::StatusOr<v1::Table> t = client_->GetTable("t");
  ASSERT_TRUE(t.ok()) << t.status();
  EXPECT_EQ(t->total_updates(), 16u * 256);
  EXPECT_TRUE(client_->Lookup("t", {0, 1, kEntries - 1}).ok());
  // Changes to tables are refused while the disk is known to fail, and
  // change nothing (the outsider review saw a reset, a delete and a create
  // answered UNAVAILABLE and all applied, and on disk after a restart).
  v1::Table other;
  other.set_name("other");
  other.add_shape(4);
  for (const absl::Status& refused :
       {client_->CreateTable(other).status(), client_->ResetTable("t").status(),
        client_->DeleteTable("t")}) {
    EXPECT_EQ(refused.code(), absl::StatusCode::kUnavailable) << refused;
    EXPECT_NE(refused.message().find("nothing was changed"), std::string::npos) << refused;
  }
  EXPECT_EQ(client_->GetTable("other").status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(client_->GetTable("t")->total_updates(), 16u * 256);
  // The operator hears of it, once.
  EXPECT_NE(Slurp(dir_ / "ccbetad.log").find("a commit failed"), std::string::npos);
  // `ccbeta observe` waits for durability as long as its --timeout, not
  // 30 s whatever it says (found by the outsider review of issue 18).
  const std::string observe =
      absl::StrCat(CCBETA_CLI_PATH, " --server=", target_, " --timeout=2s observe t 0 1.0 2>",
                   dir_.string(), "/observe.err");
  const int status = std::system(observe.c_str());
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 1) << status;
  EXPECT_NE(Slurp(dir_ / "observe.err").find("not drained after 2s"), std::string::npos)
      << Slurp(dir_ / "observe.err");
  // A load stops at its first batch and says the rest was not sent (the
  // server's "done, but not yet durable" of one batch read as the whole
  // load's: the session 17 outsider's).
  const std::string load = absl::StrCat(CCBETA_CLI_PATH, " --server=", target_,
                                        " --timeout=2s load t ", dir_.string(), "/t.csv 2>",
                                        dir_.string(), "/load.err");
  const int loaded = std::system(load.c_str());
  EXPECT_TRUE(WIFEXITED(loaded) && WEXITSTATUS(loaded) == 1) << loaded;
  EXPECT_NE(Slurp(dir_ / "load.err").find("stopped at line 4097 with 0 entries loaded"),
            std::string::npos)
      << Slurp(dir_ / "load.err");
  EXPECT_NE(Slurp(dir_ / "load.err").find("the rest of the file not sent"), std::string::npos);

  FreeDisk();
  ASSERT_TRUE(WaitHealth("SERVING")) << "the server did not recover by itself";
  EXPECT_NE(Slurp(dir_ / "ccbetad.log").find("commits succeed again"), std::string::npos);
  durable = client_->Sync("p");
  ASSERT_TRUE(durable.ok()) << durable.status();
  EXPECT_EQ(*durable, 16u);
  // And it is on disk: across a crash.
  CloseStream();
  daemon_->Kill();
  StartDaemon();
  EXPECT_EQ(testing::LastApplied(client_->stub(), "p"), 16u);
  // The CLI's update too: applied and held while the disk was full, it went
  // to disk in the first commit that succeeded.
  EXPECT_EQ(client_->GetTable("t")->total_updates(), 16u * 256 + 1);
  EXPECT_EQ(client_->GetTable("other").status().code(), absl::StatusCode::kNotFound);
}

// The systemd watchdog is fed while the disk is full: health says
// NOT_SERVING, but the server is alive and waits for space, which a restart
// would not give it (docs/DEPLOY.md).
TEST_P(FullDiskTest, TheWatchdogIsFedWhileTheDiskIsFull) {
  testing::NotifySocket notify(dir_ / "notify");
  ASSERT_TRUE(notify.bound());
  setenv("NOTIFY_SOCKET", (dir_ / "notify").c_str(), 1);
  setenv("WATCHDOG_USEC", "300000", 1);  // 0.3 s: a WATCHDOG=1 every 0.1 s
  StartDaemon();
  unsetenv("NOTIFY_SOCKET");
  unsetenv("WATCHDOG_USEC");
  CreateTable();
  OpenStream();
  Send();
  FillDisk();
  for (int i = 0; i < 10; ++i) Send();
  ASSERT_TRUE(WaitHealth("NOT_SERVING")) << "health did not notice the full disk";
  notify.Collect(absl::Milliseconds(300));  // what came before
  // Five feeds while it is full (about one every 0.1 s), waited for.
  const std::string while_full = notify.Collect(absl::Seconds(30), "WATCHDOG=1", 5);
  EXPECT_EQ(client_->Health().value_or(""), "NOT_SERVING");  // still full all along
  EXPECT_GE(testing::NotifySocket::Count(while_full, "WATCHDOG=1"), 5) << while_full;
  FreeDisk();
  EXPECT_TRUE(WaitHealth("SERVING"));
}

TEST_P(FullDiskTest, ACrashWhileTheDiskIsFullLosesOnlyWhatWasNeverReportedDurable) {
  StartDaemon();
  CreateTable();
  OpenStream();
  for (int i = 0; i < 3; ++i) Send();
  ASSERT_TRUE(client_->Sync("p").ok());
  Send();
  Send();
  // Batches 4 and 5 may or may not reach the disk before it is full: what
  // counts is that nothing reported durable is lost.
  FillDisk();
  for (int i = 0; i < 10; ++i) Send();
  ASSERT_TRUE(WaitHealth("NOT_SERVING"));
  Send();
  const uint64_t told = max_durable_told_;
  EXPECT_GE(told, 3u);
  EXPECT_LT(told, next_seq_ - 1) << "the full disk stopped nothing";
  CloseStream();
  daemon_->Kill();
  FreeDisk();
  StartDaemon();
  const uint64_t persisted = testing::LastApplied(client_->stub(), "p");
  EXPECT_GE(persisted, told) << "lost what was reported durable";
  EXPECT_LT(persisted, next_seq_ - 1);
  EXPECT_EQ(client_->GetTable("t")->total_updates(), persisted * 256)
      << "a batch was half persisted";
  store::Database::Options o;
  o.create = false;
  auto db = store::Database::Open(db_, o);
  ASSERT_TRUE(db.ok());
  EXPECT_EQ(*(*db)->QueryText("PRAGMA integrity_check"), "ok");
}

TEST_F(DiskFaultsTest, AFailedFsyncIsFatalAndTheRestartRecovers) {
  const fs::path flag = dir_ / "fail-fsync";
  StartDaemon({{"CCBETA_FAIL_FSYNC_FLAG", flag.string()}});
  CreateTable();
  OpenStream();
  for (int i = 0; i < 3; ++i) Send();
  ASSERT_TRUE(client_->Sync("p").ok());
  std::ofstream(flag) << "fail\n";
  // The next commit's fsync fails: ccbetad exits 3 rather than guess.
  for (int i = 0; i < 3; ++i) {
    v1::UpdateRequest r;
    r.mutable_batch()->set_seq(next_seq_++);
    r.mutable_batch()->set_table("t");
    r.mutable_batch()->add_keys(1);
    r.mutable_batch()->add_values(1.0);
    v1::UpdateResponse reply;
    if (!stream_->Write(r)) break;
    while (stream_->Read(&reply)) {
      max_durable_told_ = std::max(max_durable_told_, reply.durable_seq());
      if (reply.has_result()) break;
    }
  }
  EXPECT_EQ(daemon_->Wait(), 3);
  std::ifstream log(dir_ / "ccbetad.log");
  const std::string text((std::istreambuf_iterator<char>(log)), {});
  EXPECT_NE(text.find("fatal: a commit failed"), std::string::npos) << text;
  const uint64_t told = max_durable_told_;
  CloseStream();
  StartDaemon();  // without the shim
  EXPECT_GE(testing::LastApplied(client_->stub(), "p"), told);
  EXPECT_GE(told, 3u);
}

// Issue 20: a failed fsync of the database file, which only checkpoints do
// (a commit fsyncs the write-ahead log), is as fatal as a commit's. SQLite's
// autocheckpoint drops its error, and the server went on as if the disk
// were sound. Now it exits 3 before acknowledging the commit the checkpoint
// followed, and the restart has everything acknowledged before.
TEST_F(DiskFaultsTest, AFailedFsyncInACheckpointIsFatalAndTheRestartRecovers) {
  const fs::path flag = dir_ / "fail-fsync";
  StartDaemon({{"CCBETA_FAIL_FSYNC_FLAG", flag.string()}, {"CCBETA_FAIL_FSYNC_NAME", db_}});
  CreateTable();
  OpenStream();
  for (int i = 0; i < 3; ++i) Send();
  ASSERT_TRUE(client_->Sync("p").ok());
  std::ofstream(flag) << "fail\n";
  // Commits go on (their fsyncs are the log's) until the log passes a
  // checkpoint's slice (2 MiB, about 110 of these batches) and the
  // checkpoint's thread fsyncs the file.
  for (int i = 0; i < 5000 && !daemon_->Exited(); ++i) {
    v1::UpdateRequest r;
    r.mutable_batch()->set_seq(next_seq_++);
    r.mutable_batch()->set_table("t");
    for (uint64_t k = 0; k < 256; ++k) {
      r.mutable_batch()->add_keys((k * 251 + i) % kEntries);
      r.mutable_batch()->add_values(0.5);
    }
    v1::UpdateResponse reply;
    if (!stream_->Write(r)) break;
    bool answered = false;
    while (stream_->Read(&reply)) {
      max_durable_told_ = std::max(max_durable_told_, reply.durable_seq());
      if (reply.has_result()) {
        answered = true;
        break;
      }
    }
    if (!answered) break;
  }
  for (int i = 0; i < 500 && !daemon_->Exited(); ++i) absl::SleepFor(absl::Milliseconds(20));
  ASSERT_TRUE(daemon_->Exited()) << "5,000 batches after the database's fsyncs began to fail, "
                                    "ccbetad still served";
  EXPECT_EQ(daemon_->Wait(), 3);
  const std::string log = Slurp(dir_ / "ccbetad.log");
  EXPECT_NE(log.find("fatal: a checkpoint failed"), std::string::npos) << log;
  const uint64_t told = max_durable_told_;
  CloseStream();
  StartDaemon();  // without the shim
  EXPECT_GE(testing::LastApplied(client_->stub(), "p"), told);
  EXPECT_GE(told, 3u);
  client_.reset();
  daemon_->Kill();
  auto db = store::Database::Open(db_, {});
  ASSERT_TRUE(db.ok());
  EXPECT_EQ((*db)->QueryText("PRAGMA integrity_check").value_or("?"), "ok");
}

// Issue 20: checkpoints run on a thread of their own. One in the commit's
// path (SQLite's autocheckpoint, every 4 MiB of log here) held up every
// commit behind it: a 64 MiB checkpoint stalled commits for 55-65 ms at 1M
// updates/s. Here the database file's fsyncs, which only checkpoints make,
// hang: commits go on and become durable regardless, far past the old
// autocheckpoint size, and once the disk answers everything is there.
TEST_F(DiskFaultsTest, ACheckpointThatHangsDoesNotHoldUpCommits) {
  const fs::path flag = dir_ / "stall-fsync";
  StartDaemon({{"CCBETA_STALL_FSYNC_FLAG", flag.string()}, {"CCBETA_STALL_FSYNC_NAME", db_}});
  CreateTable();
  OpenStream();
  Send();
  ASSERT_TRUE(client_->Sync("p").ok());
  std::ofstream(flag) << "stall\n";
  const fs::path wal = db_ + "-wal";
  // About 18 KiB of log a batch: 12 MiB is three times the old size.
  for (int i = 0; i < 5000 && fs::file_size(wal) < (12 << 20); ++i) Send();
  ASSERT_GE(fs::file_size(wal), 12u << 20) << "the log stopped growing: commits were held up";
  const absl::StatusOr<uint64_t> durable = client_->Sync("p");
  ASSERT_TRUE(durable.ok()) << "with the database's fsyncs hanging, commits stopped: "
                            << durable.status();
  EXPECT_EQ(*durable, next_seq_ - 1);
  fs::remove(flag);
  for (int i = 0; i < 20; ++i) Send();
  ASSERT_TRUE(client_->Sync("p").ok());
  const uint64_t told = next_seq_ - 1;
  CloseStream();
  client_.reset();
  daemon_->Kill();
  StartDaemon();
  EXPECT_EQ(testing::LastApplied(client_->stub(), "p"), told);
  client_.reset();
  daemon_->Kill();
  auto db = store::Database::Open(db_, {});
  ASSERT_TRUE(db.ok());
  EXPECT_EQ((*db)->QueryText("PRAGMA integrity_check").value_or("?"), "ok");
}

// The commit interval runs from one commit's start to the next's: after a
// commit slower than the interval (its fsync held 1.5 s here, the interval
// 1 s) the next starts at once. Before, it waited a full interval after
// every commit: at 1M updates/s into 16M entries that made the cycle 23 ms
// where the commits took 13, and the lag p50 31 ms (12 after; issue 20).
// The stream's durable_seq is read, not Sync's: a Sync wakes the committer.
TEST_F(DiskFaultsTest, ACommitSlowerThanTheIntervalIsFollowedByTheNextAtOnce) {
  const fs::path flag = dir_ / "stall-fsync";
  StartDaemon({{"CCBETA_STALL_FSYNC_FLAG", flag.string()}}, {"--commit_interval=1s"});
  CreateTable();
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
  auto stream = client_->stub()->Update(&context);
  v1::UpdateRequest open;
  open.mutable_open()->set_producer_id("q");
  v1::UpdateResponse reply;
  ASSERT_TRUE(stream->Write(open) && stream->Read(&reply));
  auto send = [&](uint64_t seq) {
    v1::UpdateRequest r;
    r.mutable_batch()->set_seq(seq);
    r.mutable_batch()->set_table("t");
    r.mutable_batch()->add_keys(seq);
    r.mutable_batch()->add_values(1.0);
    ASSERT_TRUE(stream->Write(r));
  };
  auto durable = [&](uint64_t seq) {
    while (reply.durable_seq() < seq) {
      if (!stream->Read(&reply)) return false;
    }
    return true;
  };
  send(1);
  ASSERT_TRUE(durable(1));
  std::ofstream(flag) << "stall\n";
  send(2);  // its commit comes within the interval, and is held
  absl::SleepFor(absl::Milliseconds(1500));
  send(3);  // waits for the next commit
  fs::remove(flag);
  const absl::Time freed = absl::Now();
  ASSERT_TRUE(durable(3));
  // At once: the commit's own time (a few ms, more sanitized). A full
  // interval after the held commit would be 1 s.
  EXPECT_LT(absl::Now() - freed, absl::Milliseconds(600));
  context.TryCancel();
}

// A start on a full disk (SQLite's shared-memory index needs a block) fails
// as one a restart may mend (exit 1: systemd restarts it, where exit 2 it
// does not), says the disk may be full, not that the file is corrupt (an
// operator could delete a sound database on that word: the outsider review
// of session 17), and starts once there is room.
TEST_F(DiskFaultsTest, AStartOnAFullDiskFailsAsOneARestartMends) {
  const std::vector<std::pair<std::string, std::string>> shim = {
      {"CCBETA_FULL_DISK_FLAG", (dir_ / "disk-full").string()},
      {"CCBETA_FULL_DISK_DIR", fs::canonical(dir_ / "mnt").string()}};
  StartDaemon(shim);
  CreateTable();
  client_.reset();
  daemon_->Signal(SIGTERM);
  ASSERT_EQ(daemon_->Wait(), 0);
  fs::remove(db_ + "-shm");
  std::ofstream(dir_ / "disk-full") << "full\n";
  fs::remove(dir_ / "ccbetad.log");
  ASSERT_TRUE(LaunchDaemon(shim));
  EXPECT_EQ(daemon_->Wait(), 1);
  const std::string said = Slurp(dir_ / "ccbetad.log");
  EXPECT_NE(said.find("(a full or failing disk?); the file was not changed"), std::string::npos)
      << said;
  EXPECT_EQ(said.find("corrupt"), std::string::npos) << said;
  fs::remove(dir_ / "disk-full");
  StartDaemon(shim);
  EXPECT_TRUE(client_->GetTable("t").ok());
}

// Issue 20: the write-ahead log's file is written ahead of the log once
// tables are larger than 128 MiB (2M entries): when such a table is
// created, and at each start (closing deletes the file).
TEST_F(DiskFaultsTest, TheLogIsPreallocatedForLargeTablesAtCreationAndAtEachStart) {
  const fs::path wal = db_ + "-wal";
  StartDaemon();
  CreateTable();  // 65,536 entries: not for it
  EXPECT_LT(fs::file_size(wal), uintmax_t{1} << 20);
  ASSERT_TRUE(client_->CreateTable(BigTable()).ok());
  EXPECT_EQ(fs::file_size(wal), kPreallocatedLog);
  OpenStream();
  Send();
  ASSERT_TRUE(client_->Sync("p").ok());
  CloseStream();
  client_.reset();
  daemon_->Signal(SIGTERM);
  daemon_->Wait();
  EXPECT_FALSE(fs::exists(wal));
  StartDaemon();
  EXPECT_EQ(fs::file_size(wal), kPreallocatedLog) << "not written at the start";
  EXPECT_EQ(testing::LastApplied(client_->stub(), "p"), 1u);
}

// A disk without room for it (a 16 MiB tmpfs): the file is left as it was,
// the operator is told, and commits go on, making the log longer as they
// need.
TEST_F(DiskFaultsTest, ALogThatCannotBePreallocatedIsLeftAsItWasAndCommitsGoOn) {
  ASSERT_TRUE(MountSmallDisk()) << "mounting a tmpfs needs root: " << std::strerror(errno);
  const fs::path wal = db_ + "-wal";
  StartDaemon();
  CreateTable();
  ASSERT_TRUE(client_->CreateTable(BigTable()).ok());
  EXPECT_LT(fs::file_size(wal), uintmax_t{1} << 20) << "the disk's last space was kept";
  EXPECT_NE(Slurp(dir_ / "ccbetad.log").find("commits will make the log longer as they go"),
            std::string::npos)
      << Slurp(dir_ / "ccbetad.log");
  OpenStream();
  for (int i = 0; i < 10; ++i) Send();
  const absl::StatusOr<uint64_t> durable = client_->Sync("p");
  ASSERT_TRUE(durable.ok()) << durable.status();
  EXPECT_EQ(*durable, 10u);
  EXPECT_EQ(client_->Health().value_or(""), "SERVING");
}

// Issue 20: a client whose server stops committing (its disk stalls) keeps
// no more than its retention bound. The server still applies and answers
// every batch, but none becomes durable, so the client must keep them all
// (it resends them if the server restarts): Add waits at the bound, or, not
// blocking, fails with RESOURCE_EXHAUSTED; when the disk is back everything
// goes through, once.
TEST_F(DiskFaultsTest, AStreamWhoseServerStopsCommittingStaysWithinItsBound) {
  const fs::path flag = dir_ / "stall-fsync";
  StartDaemon({{"CCBETA_STALL_FSYNC_FLAG", flag.string()}});
  CreateTable();
  std::ofstream(flag) << "stall\n";
  constexpr size_t kBound = 256 << 10;  // 16,384 pairs of 16 bytes
  constexpr uint64_t kPairs = 100'000;
  UpdateStream::Options o;
  o.producer_id = "waits";
  o.max_batch_updates = 256;
  o.max_retained_bytes = kBound;
  std::atomic<uint64_t> failed{0};
  auto on_result = [&](const UpdateStream::Result& r) { failed += r.status.ok() ? 0 : 1; };
  auto waits = *UpdateStream::Open(client_->stub(), o, on_result);
  std::atomic<uint64_t> added{0};
  std::thread adder([&] {
    for (uint64_t i = 0; i < kPairs; ++i) {
      if (!waits->Add("t", i % kEntries, 1.0).ok()) return;
      ++added;
    }
  });
  // Until Add has waited for 1 s (at most 30 s in all).
  uint64_t seen = 0;
  for (int quiet = 0, i = 0; quiet < 10 && i < 300; ++i) {
    absl::SleepFor(absl::Milliseconds(100));
    quiet = added.load() == seen ? quiet + 1 : 0;
    seen = added.load();
  }
  EXPECT_LT(seen, kPairs);
  // At the bound, past it by at most the pair that reached it.
  EXPECT_GE(waits->retained_bytes(), kBound);
  EXPECT_LE(waits->retained_bytes(), kBound + 17);
  // 16 bytes a pair, and a byte for the name "t" a batch (the one being
  // gathered is not counted in retained_batches).
  const size_t names = waits->retained_bytes() - seen * 16;
  EXPECT_GE(names, waits->retained_batches());
  EXPECT_LE(names, waits->retained_batches() + 1);

  o.producer_id = "fails";
  o.block_when_full = false;
  auto fails = *UpdateStream::Open(client_->stub(), o, on_result);
  absl::Status full;
  uint64_t taken = 0;
  while (taken < kPairs && (full = fails->Add("t", taken % kEntries, 1.0)).ok()) ++taken;
  EXPECT_TRUE(absl::IsResourceExhausted(full)) << full;
  EXPECT_NE(full.message().find("max_retained_bytes 262144"), absl::string_view::npos) << full;
  EXPECT_GE(fails->retained_bytes(), taken * 16);
  EXPECT_LE(fails->retained_bytes(), taken * 16 + fails->retained_batches() + 1);
  EXPECT_GE(fails->retained_bytes(), kBound);
  EXPECT_LE(fails->retained_bytes(), kBound + 17);
  EXPECT_EQ(added.load(), seen);  // still waiting

  fs::remove(flag);  // the disk is back
  adder.join();
  EXPECT_EQ(added.load(), kPairs);
  ASSERT_TRUE(waits->Drain(absl::Seconds(60), /*durable=*/true).ok());
  ASSERT_TRUE(fails->Drain(absl::Seconds(60), /*durable=*/true).ok());
  EXPECT_EQ(waits->retained_bytes(), 0u);
  EXPECT_EQ(failed.load(), 0u);
  EXPECT_EQ(client_->GetTable("t")->total_updates(), kPairs + taken);
}

}  // namespace
}  // namespace ccbeta
