// The SQLite wrapper's background checkpoint (`Database::CheckpointInBackground`)
// on a real file: the write-ahead log it keeps stays bounded while commits
// follow one another without a pause, and everything committed is there;
// the log's file written ahead (`Database::PreallocateLog`) loses nothing.

#include "server/store/sqlite.h"

#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

#include "gtest/gtest.h"

namespace ccbeta::store {
namespace {

namespace fs = std::filesystem;

std::string Slurp(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

class SqliteTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::path(::testing::TempDir()) /
           ("sqlite_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    path_ = (dir_ / "db").string();
  }
  void TearDown() override { fs::remove_all(dir_); }

  fs::path dir_;
  std::string path_;
};

TEST_F(SqliteTest, TheBackgroundCheckpointKeepsTheLogNearItsSizeWhileCommitsGoOn) {
  constexpr int64_t kLogBytes = 1 << 20;
  constexpr int kCommits = 400, kRows = 50;
  const std::vector<uint8_t> blob(32 << 10, 7);  // 12.5 MiB in all: 12 times the size
  uintmax_t largest = 0;
  {
    auto db = Database::Open(path_, {});
    ASSERT_TRUE(db.ok()) << db.status();
    ASSERT_TRUE((*db)->Exec("PRAGMA journal_mode=WAL; PRAGMA synchronous=FULL").ok());
    ASSERT_TRUE((*db)->Exec("CREATE TABLE t(k INTEGER PRIMARY KEY, n INTEGER, v BLOB)").ok());
    ASSERT_TRUE((*db)->CheckpointInBackground(kLogBytes).ok());
    EXPECT_FALSE((*db)->CheckpointInBackground(kLogBytes).ok()) << "started twice";
    auto put = (*db)->Prepare("INSERT OR REPLACE INTO t VALUES(?, ?, ?)");
    ASSERT_TRUE(put.ok());
    for (int i = 0; i < kCommits; ++i) {
      auto tx = Transaction::Begin(**db);
      ASSERT_TRUE(tx.ok());
      ASSERT_TRUE(put->BindInt(0, i % kRows).ok());
      ASSERT_TRUE(put->BindInt(1, i).ok());
      ASSERT_TRUE(put->BindBlob(2, blob).ok());
      ASSERT_TRUE(put->Run().ok());
      ASSERT_TRUE(tx->Commit().ok());
      largest = std::max(largest, fs::file_size(path_ + "-wal"));
    }
    EXPECT_TRUE((*db)->checkpoint_error().ok());
  }
  // The log starts over once it is its size and the thread is idle (the
  // commit copies the rest), so it grows past its size by what commits
  // write while the thread finishes a pass (measured 1.1-1.9 MiB here, with
  // the disk's noise). At twice its size the commit waits for the thread:
  // never more than that and one commit (32 KiB and its pages). Without the
  // commit's part the log never started over (a pass held a read lock when
  // it would), and without any checkpoint it ran to 12.5 MiB.
  EXPECT_LE(largest, uintmax_t{2 * kLogBytes + (128 << 10)});
  EXPECT_GT(largest, uintmax_t{kLogBytes} / 2);
  EXPECT_FALSE(fs::exists(path_ + "-wal")) << "closing copies the log in";
  auto db = Database::Open(path_, {});
  ASSERT_TRUE(db.ok());
  EXPECT_EQ((*db)->QueryInt("SELECT sum(n) FROM t").value_or(-1),
            (kCommits - kRows + kCommits - 1) * kRows / 2);
  EXPECT_EQ((*db)->QueryText("PRAGMA integrity_check").value_or("?"), "ok");
}

// Session 16's outsider: a reader of its own holding a snapshot kept the
// log from starting over, and the file stayed at 371 MB after it let go.
// It grows while the reader holds on (SQLite can do nothing else), and is
// cut back to four times its size once the log starts over.
TEST_F(SqliteTest, ALogThatAReaderMadeLongIsCutBackAfterwards) {
  constexpr int64_t kLogBytes = 1 << 20;
  auto db = Database::Open(path_, {});
  ASSERT_TRUE(db.ok());
  ASSERT_TRUE((*db)->Exec("PRAGMA journal_mode=WAL; PRAGMA synchronous=NORMAL").ok());
  ASSERT_TRUE((*db)->Exec("CREATE TABLE t(k INTEGER PRIMARY KEY, v BLOB)").ok());
  ASSERT_TRUE((*db)->CheckpointInBackground(kLogBytes).ok());
  auto put = (*db)->Prepare("INSERT OR REPLACE INTO t VALUES(?, ?)");
  ASSERT_TRUE(put.ok());
  const std::vector<uint8_t> blob(32 << 10, 7);
  auto commit = [&](int i) {
    ASSERT_TRUE(put->BindInt(0, i % 50).ok());
    ASSERT_TRUE(put->BindBlob(1, blob).ok());
    ASSERT_TRUE(put->Run().ok());
  };
  auto reader = Database::Open(path_, {});
  ASSERT_TRUE(reader.ok());
  ASSERT_TRUE((*reader)->Exec("BEGIN").ok());
  ASSERT_TRUE((*reader)->QueryInt("SELECT count(*) FROM t").ok());
  for (int i = 0; i < 250; ++i) commit(i);  // about 10 MiB
  const uintmax_t held = fs::file_size(path_ + "-wal");
  EXPECT_GT(held, uintmax_t{8} << 20);
  ASSERT_TRUE((*reader)->Exec("COMMIT").ok());
  for (int i = 0; i < 250; ++i) commit(i);
  EXPECT_LE(fs::file_size(path_ + "-wal"), uintmax_t{4 * kLogBytes + (128 << 10)})
      << "held at " << held;
  EXPECT_TRUE((*db)->checkpoint_error().ok());
}

// The log's file written whole ahead of the log (issue 20: a commit that
// makes it longer is slow to make durable). What was in it stays, what
// follows is zeros, and a crash's image of the files (the database and its
// log copied while the connection is idle: all that SQLite has on disk)
// opens with every commit, frames written over the zeros and all. Once with
// a log that had frames, once with an empty one (its header zeros too).
TEST_F(SqliteTest, APreallocatedLogKeepsItsFramesAndACrashLosesNothing) {
  constexpr int64_t kLogBytes = 1 << 20;
  const std::vector<uint8_t> blob(32 << 10, 7);
  for (const bool empty : {false, true}) {
    SCOPED_TRACE(empty ? "an empty log" : "a log with frames");
    const std::string wal = path_ + "-wal";
    if (empty) {
      // Closed cleanly, the log is copied in and deleted; the first read
      // makes it again, empty.
      auto db = Database::Open(path_, {});
      ASSERT_TRUE(db.ok());
      ASSERT_EQ((*db)->QueryInt("SELECT count(*) FROM t").value_or(-1), 10);
      ASSERT_EQ(fs::file_size(wal), 0u);
    }
    auto db = Database::Open(path_, {});
    ASSERT_TRUE(db.ok()) << db.status();
    ASSERT_TRUE((*db)->Exec("PRAGMA journal_mode=WAL; PRAGMA synchronous=FULL").ok());
    ASSERT_TRUE((*db)->Exec("CREATE TABLE IF NOT EXISTS t(k INTEGER PRIMARY KEY, v BLOB)").ok());
    auto put = (*db)->Prepare("INSERT OR REPLACE INTO t VALUES(?, ?)");
    ASSERT_TRUE(put.ok());
    auto commit = [&](int from, int to) {
      auto tx = Transaction::Begin(**db);
      ASSERT_TRUE(tx.ok());
      for (int i = from; i < to; ++i) {
        ASSERT_TRUE(put->BindInt(0, i).ok());
        ASSERT_TRUE(put->BindBlob(1, blob).ok());
        ASSERT_TRUE(put->Run().ok());
      }
      ASSERT_TRUE(tx->Commit().ok());
    };
    if (!empty) commit(0, 10);
    EXPECT_TRUE(absl::IsFailedPrecondition((*db)->PreallocateLog()));
    ASSERT_TRUE((*db)->CheckpointInBackground(kLogBytes).ok());
    const uintmax_t before = fs::file_size(wal);
    EXPECT_EQ(before == 0, empty);
    const std::string head = Slurp(wal);
    ASSERT_TRUE((*db)->PreallocateLog().ok());
    const int64_t page = (*db)->QueryInt("PRAGMA page_size").value_or(0);
    const int64_t restart = kLogBytes / (page + 24);  // frames
    const uintmax_t want = 32 + (restart + restart / 4) * (page + 24);
    EXPECT_EQ(fs::file_size(wal), want);
    const std::string after = Slurp(wal);
    EXPECT_EQ(after.substr(0, before), head);
    EXPECT_EQ(after.find_first_not_of('\0', before), std::string::npos) << "not zeros";
    ASSERT_TRUE((*db)->PreallocateLog().ok());
    EXPECT_EQ(fs::file_size(wal), want) << "written again";
    commit(10, 20);  // 320 KiB: past the old end, within the file
    commit(20, 25);
    EXPECT_EQ(fs::file_size(wal), want);
    const fs::path image = dir_ / (empty ? "crash-empty" : "crash");
    fs::create_directories(image);
    fs::copy_file(path_, image / "db");
    fs::copy_file(wal, image / "db-wal");
    auto crashed = Database::Open((image / "db").string(), {});
    ASSERT_TRUE(crashed.ok());
    EXPECT_EQ((*crashed)->QueryInt("SELECT count(*) FROM t").value_or(-1), 25);
    EXPECT_EQ((*crashed)->QueryInt("SELECT sum(length(v)) FROM t").value_or(-1),
              25 * static_cast<int64_t>(blob.size()));
    EXPECT_EQ((*crashed)->QueryText("PRAGMA integrity_check").value_or("?"), "ok");
    EXPECT_TRUE((*db)->checkpoint_error().ok());
    // The rows of the next round's start.
    ASSERT_TRUE((*db)->Exec("DELETE FROM t WHERE k >= 10").ok());
  }
}

// What is at the log's name is only written if it is a regular file: a
// FIFO put there does not hold the start up (opened blocking, it waited for
// a reader for good) and a device behind a link is not written to.
TEST_F(SqliteTest, ALogThatIsNotARegularFileIsNotWritten) {
  auto db = Database::Open(path_, {});
  ASSERT_TRUE(db.ok());
  ASSERT_TRUE((*db)->Exec("PRAGMA journal_mode=WAL; CREATE TABLE t(k INTEGER PRIMARY KEY)").ok());
  ASSERT_TRUE((*db)->CheckpointInBackground(1 << 20).ok());
  const std::string wal = path_ + "-wal";
  fs::rename(wal, wal + ".real");  // SQLite keeps its own descriptor of it
  ASSERT_EQ(::mkfifo(wal.c_str(), 0600), 0);
  EXPECT_FALSE((*db)->PreallocateLog().ok());
  fs::remove(wal);
  fs::create_symlink("/dev/null", wal);
  const absl::Status device = (*db)->PreallocateLog();
  EXPECT_TRUE(absl::IsFailedPrecondition(device)) << device;
  EXPECT_NE(device.message().find("not a regular file"), std::string::npos) << device;
  fs::remove(wal);
  fs::rename(wal + ".real", wal);
  ASSERT_TRUE((*db)->Exec("INSERT INTO t VALUES(1)").ok());
  EXPECT_EQ((*db)->QueryInt("SELECT count(*) FROM t").value_or(-1), 1);
}

TEST_F(SqliteTest, TheBackgroundCheckpointNeedsWalMode) {
  auto db = Database::Open(path_, {});
  ASSERT_TRUE(db.ok());
  ASSERT_TRUE((*db)->Exec("CREATE TABLE t(k INTEGER PRIMARY KEY)").ok());
  const absl::Status status = (*db)->CheckpointInBackground(1 << 20);
  EXPECT_TRUE(absl::IsFailedPrecondition(status)) << status;
}

}  // namespace
}  // namespace ccbeta::store
