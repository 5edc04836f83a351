// The store against real SQLite files in a temporary folder.

#include "server/store/estimator_store.h"

#include <unistd.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>

#include "absl/synchronization/notification.h"
#include "gtest/gtest.h"
#include "server/store/group_committer.h"

namespace ccbeta::store {
namespace {

namespace fs = std::filesystem;

class StoreTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::path(::testing::TempDir()) /
           ("store_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string Path(const std::string& name) const { return (dir_ / name).string(); }

  fs::path dir_;
};

std::string ReadAll(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

TableConfig Config(const std::string& name, std::vector<uint32_t> shape, StepSizeRule rule) {
  TableConfig c;
  c.name = name;
  c.shape = std::move(shape);
  c.rule = std::move(rule);
  c.initial_estimate = 0.5;
  c.description = "test table '" + name + "'";
  return c;
}

void ExpectSameRegistries(const EstimatorRegistry& a, const EstimatorRegistry& b) {
  const std::vector<TableInfo> ta = a.ListTables(), tb = b.ListTables();
  ASSERT_EQ(ta.size(), tb.size());
  for (size_t i = 0; i < ta.size(); ++i) {
    EXPECT_TRUE(SameConfig(ta[i].config, tb[i].config)) << ta[i].config.name;
    EXPECT_EQ(ta[i].id, tb[i].id);
    EXPECT_EQ(ta[i].total_updates, tb[i].total_updates);
    const std::vector<EntryState> ea = *a.Read(ta[i].config.name, 0, ta[i].entries);
    const std::vector<EntryState> eb = *b.Read(tb[i].config.name, 0, tb[i].entries);
    ASSERT_EQ(ea.size(), eb.size());
    EXPECT_EQ(std::memcmp(ea.data(), eb.data(), ea.size() * sizeof(EntryState)), 0)
        << ta[i].config.name;
  }
}

// Applies pseudo-random batches from producer `p` starting at `seq`.
void Churn(EstimatorRegistry& r, const std::string& p, uint64_t first_seq, int batches,
           const std::string& table, uint64_t entries) {
  uint64_t x = first_seq * 2654435761u;
  for (int b = 0; b < batches; ++b) {
    std::vector<uint64_t> keys;
    std::vector<double> values;
    for (int i = 0; i < 50; ++i) {
      x = x * 6364136223846793005u + 1442695040888963407u;
      keys.push_back((x >> 33) % entries);
      values.push_back(static_cast<double>(x >> 40) / (1 << 24) - 0.5);
    }
    ASSERT_TRUE(r.ApplyBatch(p, first_seq + b, table, keys, values, {}).ok());
  }
}

TEST_F(StoreTest, WriteThenLoadIsBitIdentical) {
  EstimatorRegistry live({});
  ASSERT_TRUE(live.CreateTable(Config("cc", {100, 4}, *CcBetaRule::Create({}))).ok());
  CcBetaRule::Params raw;
  raw.normalisation = CcBetaRule::Normalisation::kRaw;
  raw.weighting = CcBetaRule::Weighting::kCc2;
  raw.k = 0.7;
  ASSERT_TRUE(live.CreateTable(Config("raw", {33}, *CcBetaRule::Create(raw))).ok());
  ASSERT_TRUE(live.CreateTable(Config("fixed", {7, 7}, *FixedRule::Create(0.25))).ok());
  ASSERT_TRUE(live.CreateTable(Config("mean", {10}, *ReducingRule::Create())).ok());
  {
    absl::StatusOr<std::unique_ptr<EstimatorStore>> store = EstimatorStore::Open({Path("db")});
    ASSERT_TRUE(store.ok()) << store.status();
    EstimatorRegistry::Cut cut;
    for (int round = 0; round < 3; ++round) {
      Churn(live, "p1", 1 + round * 10, 10, "cc", 400);
      Churn(live, "p2", 1 + round * 10, 10, "raw", 33);
      Churn(live, "p3", 1 + round * 10, 10, round == 1 ? "fixed" : "mean", round == 1 ? 49 : 10);
      live.TakeCut(cut);
      ASSERT_TRUE((*store)->Write(cut).ok());
    }
  }
  EstimatorRegistry loaded({});
  absl::StatusOr<std::unique_ptr<EstimatorStore>> store = EstimatorStore::Open({Path("db")});
  ASSERT_TRUE(store.ok()) << store.status();
  ASSERT_TRUE((*store)->LoadInto(loaded).ok());
  ExpectSameRegistries(live, loaded);
  EXPECT_EQ(loaded.LastApplied("p1"), 30u);
  EXPECT_EQ(loaded.DurableSeq("p3"), 30u);
}

TEST_F(StoreTest, ResetAndDeleteArePersisted) {
  EstimatorRegistry live({});
  ASSERT_TRUE(live.CreateTable(Config("a", {200}, *FixedRule::Create(0.5))).ok());
  ASSERT_TRUE(live.CreateTable(Config("b", {200}, *FixedRule::Create(0.5))).ok());
  auto store = *EstimatorStore::Open({Path("db")});
  EstimatorRegistry::Cut cut;
  Churn(live, "p", 1, 5, "a", 200);
  Churn(live, "q", 1, 5, "b", 200);
  live.TakeCut(cut);
  ASSERT_TRUE(store->Write(cut).ok());
  ASSERT_TRUE(live.ResetTable("a").ok());
  ASSERT_TRUE(live.DeleteTable("b").ok());
  Churn(live, "p", 6, 1, "a", 200);  // after the reset, in the same commit
  live.TakeCut(cut);
  ASSERT_TRUE(store->Write(cut).ok());
  store.reset();

  EstimatorRegistry loaded({});
  ASSERT_TRUE((*EstimatorStore::Open({Path("db")}))->LoadInto(loaded).ok());
  ExpectSameRegistries(live, loaded);
  EXPECT_EQ(loaded.GetTable("b").status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(loaded.GetTable("a")->total_updates, 50u);
  // The id of the deleted table is never handed out again.
  ASSERT_TRUE(loaded.CreateTable(Config("c", {1}, *ReducingRule::Create())).ok());
  EXPECT_EQ(loaded.GetTable("c")->id, 3u);
}

TEST_F(StoreTest, RefusesAFileThatIsNotSqliteAndLeavesIt) {
  const std::string path = Path("notes.db");
  { std::ofstream(path) << "these are my notes, not a database\n"; }
  const std::string before = ReadAll(path);
  absl::StatusOr<std::unique_ptr<EstimatorStore>> store = EstimatorStore::Open({path});
  EXPECT_EQ(store.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_NE(store.status().message().find(path), absl::string_view::npos) << store.status();
  EXPECT_EQ(ReadAll(path), before);
  EXPECT_FALSE(fs::exists(path + "-wal"));
}

TEST_F(StoreTest, RefusesACorruptDatabaseAndLeavesIt) {
  const std::string path = Path("db");
  {
    EstimatorRegistry live({});
    ASSERT_TRUE(live.CreateTable(Config("a", {5000}, *FixedRule::Create(0.5))).ok());
    Churn(live, "p", 1, 40, "a", 5000);
    auto store = *EstimatorStore::Open({path});
    EstimatorRegistry::Cut cut;
    live.TakeCut(cut);
    ASSERT_TRUE(store->Write(cut).ok());
    ASSERT_TRUE(store->Backup(Path("clean.db")).ok());  // a checkpointed, WAL-free copy
  }
  // Scribble over the middle of the copy: B-tree pages, not the header.
  std::string bytes = ReadAll(Path("clean.db"));
  ASSERT_GT(bytes.size(), 20000u);
  for (size_t i = 8192; i < 8192 + 4096; ++i) bytes[i] = static_cast<char>(i * 7);
  { std::ofstream(Path("corrupt.db"), std::ios::binary) << bytes; }
  absl::StatusOr<std::unique_ptr<EstimatorStore>> store = EstimatorStore::Open({Path("corrupt.db")});
  EXPECT_EQ(store.status().code(), absl::StatusCode::kFailedPrecondition) << store.status();
  EXPECT_EQ(ReadAll(Path("corrupt.db")), bytes);
}

TEST_F(StoreTest, RefusesAForeignOrNewerDatabase) {
  const std::string foreign = Path("foreign.db");
  {
    auto db = *Database::Open(foreign, {});
    ASSERT_TRUE(db->Exec("CREATE TABLE recipes(name TEXT)").ok());
  }
  const std::string before = ReadAll(foreign);
  absl::StatusOr<std::unique_ptr<EstimatorStore>> store = EstimatorStore::Open({foreign});
  EXPECT_EQ(store.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_NE(store.status().message().find("not a ccbeta"), absl::string_view::npos);
  EXPECT_EQ(ReadAll(foreign), before);

  const std::string newer = Path("newer.db");
  ASSERT_TRUE(EstimatorStore::Open({newer}).ok());
  {
    auto db = *Database::Open(newer, {});
    ASSERT_TRUE(db->Exec("PRAGMA user_version=99").ok());
  }
  store = EstimatorStore::Open({newer});
  EXPECT_EQ(store.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_NE(store.status().message().find("newer"), absl::string_view::npos);
}

TEST_F(StoreTest, BackupIsALoadableCopy) {
  EstimatorRegistry live({});
  ASSERT_TRUE(live.CreateTable(Config("a", {300}, *CcBetaRule::Create({}))).ok());
  Churn(live, "p", 1, 20, "a", 300);
  auto store = *EstimatorStore::Open({Path("db")});
  EstimatorRegistry::Cut cut;
  live.TakeCut(cut);
  ASSERT_TRUE(store->Write(cut).ok());
  absl::StatusOr<uint64_t> bytes = store->Backup(Path("copy.db"));
  ASSERT_TRUE(bytes.ok()) << bytes.status();
  EXPECT_EQ(*bytes, fs::file_size(Path("copy.db")));
  EstimatorRegistry loaded({});
  ASSERT_TRUE((*EstimatorStore::Open({Path("copy.db")}))->LoadInto(loaded).ok());
  ExpectSameRegistries(live, loaded);
}

TEST_F(StoreTest, GroupCommitterPublishesDurabilityAfterCommit) {
  EstimatorRegistry live({});
  ASSERT_TRUE(live.CreateTable(Config("a", {64}, *FixedRule::Create(0.5))).ok());
  auto store = *EstimatorStore::Open({Path("db")});
  absl::Mutex mu;
  std::vector<std::pair<std::string, uint64_t>> heard;
  std::vector<GroupCommitter::CommitStats> commits;
  GroupCommitter::Options options;
  options.interval = absl::Milliseconds(2);
  options.on_commit = [&](const GroupCommitter::CommitStats& c) {
    absl::MutexLock lock(&mu);
    commits.push_back(c);
  };
  GroupCommitter committer(&live, store.get(), options,
                           [&](const std::vector<std::pair<std::string, uint64_t>>& p) {
                             absl::MutexLock lock(&mu);
                             heard.insert(heard.end(), p.begin(), p.end());
                           });
  Churn(live, "p", 1, 3, "a", 64);
  const uint64_t ticket = committer.Ticket();
  absl::Notification durable;
  absl::Status told = absl::UnknownError("not called");
  committer.WhenDurable(ticket, [&](absl::Status s) {
    told = s;
    durable.Notify();
  });
  ASSERT_TRUE(durable.WaitForNotificationWithTimeout(absl::Seconds(30)));
  EXPECT_TRUE(told.ok()) << told;
  EXPECT_EQ(live.DurableSeq("p"), 3u);
  {
    absl::MutexLock lock(&mu);
    ASSERT_FALSE(heard.empty());
    EXPECT_EQ(heard.back(), std::make_pair(std::string("p"), uint64_t{3}));
    // The metrics' hook heard the commit: its write inside its lag bound.
    ASSERT_FALSE(commits.empty());
    EXPECT_GT(commits.back().write, absl::ZeroDuration());
    EXPECT_GE(commits.back().lag_bound, commits.back().write);
  }
  // What is applied before Stop is in the final commit.
  Churn(live, "p", 4, 2, "a", 64);
  ASSERT_TRUE(committer.Stop().ok());
  EXPECT_EQ(live.DurableSeq("p"), 5u);
  store.reset();
  EstimatorRegistry loaded({});
  ASSERT_TRUE((*EstimatorStore::Open({Path("db")}))->LoadInto(loaded).ok());
  ExpectSameRegistries(live, loaded);
  EXPECT_EQ(loaded.LastApplied("p"), 5u);
}

}  // namespace
}  // namespace ccbeta::store
