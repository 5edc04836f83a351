// The store against real SQLite files in a temporary folder.

#include "server/store/estimator_store.h"

#include <unistd.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>

#include "absl/strings/str_cat.h"
#include "absl/synchronization/notification.h"
#include "base/thread_nice.h"
#include "base/utf8.h"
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
    EXPECT_EQ(ta[i].damage, tb[i].damage) << ta[i].config.name;
    ASSERT_EQ(ea.size(), eb.size());
    size_t differ = 0;
    for (size_t e = 0; e < ea.size(); ++e) {
      if (std::memcmp(&ea[e], &eb[e], sizeof(EntryState)) != 0 && ++differ <= 3) {
        ADD_FAILURE() << ta[i].config.name << " entry " << e << ": estimate " << ea[e].estimate
                      << " against " << eb[e].estimate << ", count " << ea[e].count << " against "
                      << eb[e].count;
      }
    }
    EXPECT_EQ(differ, 0u) << ta[i].config.name;
  }
}

// `batches` batches of 50 pseudo-random keys of [0, keys) from producer `p`,
// seqs from `seq` + 1 on (`seq` ends at the last).
void Scatter(EstimatorRegistry& r, const std::string& p, uint64_t& seq, int batches,
             const std::string& table, uint64_t keys) {
  uint64_t x = seq * 2654435761u + std::hash<std::string>()(table);
  for (int b = 0; b < batches; ++b) {
    std::vector<uint64_t> k;
    std::vector<double> v;
    for (int i = 0; i < 50; ++i) {
      x = x * 6364136223846793005u + 1442695040888963407u;
      k.push_back((x >> 33) % keys);
      v.push_back(static_cast<double>(x >> 40) / (1 << 24) - 0.5);
    }
    ASSERT_TRUE(r.ApplyBatch(p, ++seq, table, k, v, {}).ok());
  }
}

// The same, starting at `first_seq`.
void Churn(EstimatorRegistry& r, const std::string& p, uint64_t first_seq, int batches,
           const std::string& table, uint64_t entries) {
  uint64_t seq = first_seq - 1;
  Scatter(r, p, seq, batches, table, entries);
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
  // Every parameter rule, and one whose parameters do not print short.
  for (const ParamRuleKind& kind : ParamRuleKinds()) {
    ASSERT_TRUE(
        live.CreateTable(Config(std::string(kind.name), {5}, *MakeParamRule(kind.name, {}))).ok());
  }
  ASSERT_TRUE(
      live.CreateTable(Config("idbd-third", {6},
                              *MakeParamRule("idbd", {{"theta", 1.0 / 3}, {"min_beta", 0.1 / 7}})))
          .ok());
  {
    absl::StatusOr<std::unique_ptr<EstimatorStore>> store = EstimatorStore::Open({Path("db")});
    ASSERT_TRUE(store.ok()) << store.status();
    EstimatorRegistry::Cut cut;
    for (int round = 0; round < 3; ++round) {
      Churn(live, "p1", 1 + round * 10, 10, "cc", 400);
      Churn(live, "p2", 1 + round * 10, 10, "raw", 33);
      Churn(live, "p3", 1 + round * 10, 10, round == 1 ? "fixed" : "mean", round == 1 ? 49 : 10);
      Churn(live, "p4", 1 + round * 10, 10, round == 1 ? "ccpersist" : "idbd-third",
            round == 1 ? 5 : 6);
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
  absl::StatusOr<std::unique_ptr<EstimatorStore>> store =
      EstimatorStore::Open({Path("corrupt.db")});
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

// The tables of schema version 1, as an old ccbetad made them.
constexpr const char* kVersionOneTablesAndChunks = R"sql(
      CREATE TABLE tables(
        id INTEGER PRIMARY KEY AUTOINCREMENT, name TEXT NOT NULL UNIQUE,
        shape TEXT NOT NULL, rule TEXT NOT NULL,
        k REAL, min_beta REAL, max_beta REAL, normalisation TEXT, weighting TEXT,
        beta REAL, initial_estimate REAL NOT NULL, description TEXT NOT NULL,
        total_updates INTEGER NOT NULL);
      CREATE TABLE chunks(key INTEGER PRIMARY KEY, data BLOB NOT NULL);
)sql";

// A database written by a ccbetad of schema version 1 (before the rules'
// params column) opens, is migrated in place, and keeps its tables.
TEST_F(StoreTest, MigratesAVersionOneDatabase) {
  const std::string path = Path("v1.db");
  {
    auto db = *Database::Open(path, {});
    ASSERT_TRUE(db->Exec(absl::StrCat(kVersionOneTablesAndChunks, R"sql(
      CREATE TABLE producers(producer_id TEXT PRIMARY KEY, last_seq INTEGER NOT NULL) WITHOUT ROWID;
      INSERT INTO tables VALUES(1, 'q', '4,2', 'ccbeta', 0.8, 0.01, 1, 'sign', 'cc', NULL, 0.5,
                                'old', 7);
      INSERT INTO tables VALUES(2, 'f', '3', 'fixed', NULL, NULL, NULL, NULL, NULL, 0.2, 0, '', 0);
      INSERT INTO producers VALUES('old-robot', 41);
      PRAGMA application_id=1667449428;
      PRAGMA user_version=1;)sql"))
                    .ok());
  }
  absl::StatusOr<std::unique_ptr<EstimatorStore>> store = EstimatorStore::Open({path});
  ASSERT_TRUE(store.ok()) << store.status();
  EstimatorRegistry loaded({});
  ASSERT_TRUE((*store)->LoadInto(loaded).ok());
  ASSERT_EQ(loaded.ListTables().size(), 2u);
  absl::StatusOr<TableInfo> q = loaded.GetTable("q"), f = loaded.GetTable("f");
  ASSERT_TRUE(q.ok() && f.ok());
  EXPECT_EQ(DescribeRule(q->config.rule),
            "ccbeta(k=0.8, min_beta=0.01, max_beta=1, normalisation=sign, weighting=cc)");
  EXPECT_EQ(q->total_updates, 7u);
  EXPECT_EQ(DescribeRule(f->config.rule), "fixed(beta=0.2)");
  // Version 3's producers.last_active: NULL for the old row, which keeps
  // its seq (and its TTL counts from the load).
  EXPECT_EQ(loaded.LastApplied("old-robot"), 41u);
  EXPECT_EQ(loaded.DurableSeq("old-robot"), 41u);
  store->reset();
  auto db = *Database::Open(path, {});
  EXPECT_EQ(*db->QueryInt("PRAGMA user_version"), 4);
  EXPECT_EQ(*db->QueryInt("SELECT count(*) FROM producers WHERE last_active IS NULL"), 1);
}

// Issue 17: producers were never forgotten. Their last activity is stored,
// so a restart does not restart their TTL, and an expired one's row goes.
TEST_F(StoreTest, AnExpiredProducersRowIsDeletedAndItsIdleTimeSurvivesARestart) {
  const std::string path = Path("producers.db");
  const absl::Time now = absl::Now();
  {
    auto store = *EstimatorStore::Open({path});
    EstimatorRegistry r({});
    ASSERT_TRUE(r.CreateTable(Config("q", {8}, *CcBetaRule::Create({}))).ok());
    ASSERT_TRUE(
        r.ApplyBatch("old", 1, "q", std::vector<uint64_t>{1}, std::vector<double>{1}, {}).ok());
    EstimatorRegistry::Cut cut;
    r.TakeCut(cut, now - absl::Hours(24 * 8));  // its last batch, eight days ago
    ASSERT_TRUE(store->Write(cut).ok());
    r.MarkDurable(cut);
    ASSERT_TRUE(
        r.ApplyBatch("new", 1, "q", std::vector<uint64_t>{1}, std::vector<double>{1}, {}).ok());
    r.TakeCut(cut, now);
    ASSERT_TRUE(store->Write(cut).ok());
  }
  {
    auto store = *EstimatorStore::Open({path});
    EstimatorRegistry r({});  // the default TTL: seven days
    ASSERT_TRUE(store->LoadInto(r).ok());
    EXPECT_EQ(r.LastApplied("old"), 1u);
    EXPECT_EQ(r.LastApplied("new"), 1u);
    EstimatorRegistry::Cut cut;
    r.TakeCut(cut, now + absl::Minutes(2));  // past the first expiry scan
    ASSERT_EQ(cut.expired_producers, std::vector<std::string>{"old"});
    ASSERT_TRUE(store->Write(cut).ok());
    r.MarkDurable(cut);
    EXPECT_EQ(r.LastApplied("old"), 0u);
  }
  auto store = *EstimatorStore::Open({path});
  EstimatorRegistry r({});
  ASSERT_TRUE(store->LoadInto(r).ok());
  EXPECT_EQ(r.producers(), 1u);
  EXPECT_EQ(r.LastApplied("new"), 1u);
  EXPECT_EQ(r.LastApplied("old"), 0u);
}

// A params column that does not parse or names a bad value is DATA_LOSS at
// load, naming the table.
// Issue 17: a stored table whose parameters cannot be read made the whole
// file unloadable; now that table alone loads as unreadable, beside a whole
// one.
TEST_F(StoreTest, BadStoredParamsMakeThatTableUnreadableOnly) {
  const std::string path = Path("bad.db");
  {
    absl::StatusOr<std::unique_ptr<EstimatorStore>> store = EstimatorStore::Open({path});
    ASSERT_TRUE(store.ok());
  }
  for (const char* params : {"a=abc", "a=0", "b=1", "=1"}) {
    {
      auto db = *Database::Open(path, {});
      ASSERT_TRUE(db->Exec("DELETE FROM tables").ok());
      ASSERT_TRUE(db->Exec(absl::StrCat("INSERT INTO tables(id, name, shape, rule, "
                                        "initial_estimate, description, total_updates, params) "
                                        "VALUES(1, 'h', '3', 'harmonic', 0, '', 0, '",
                                        params, "'), (2, 'g', '3', 'harmonic', 0, '', 0, 'a=2')"))
                      .ok());
    }
    absl::StatusOr<std::unique_ptr<EstimatorStore>> store = EstimatorStore::Open({path});
    ASSERT_TRUE(store.ok());
    EstimatorRegistry loaded({});
    ASSERT_TRUE((*store)->LoadInto(loaded).ok()) << params;
    absl::StatusOr<TableInfo> h = loaded.GetTable("h");
    ASSERT_TRUE(h.ok());
    EXPECT_TRUE(h->unreadable) << params;
    EXPECT_NE(h->damage.find("cannot be read"), std::string::npos) << h->damage;
    EXPECT_EQ(loaded.GetTable("g")->damage, "") << params;
  }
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

// The thread of this process named `name` (0 if none).
id_t ThreadNamed(const std::string& name) {
  for (const auto& task : std::filesystem::directory_iterator("/proc/self/task")) {
    std::ifstream comm(task.path() / "comm");
    std::string line;
    if (std::getline(comm, line) && line == name) {
      return static_cast<id_t>(std::stoul(task.path().filename().string()));
    }
  }
  return 0;
}

// After a light commit the committer's thread waits for the CPU behind the
// replies to updates (nice 10 above the process's); after a heavy one, of
// 1,024 changed entries or more, it takes the process's priority again.
TEST_F(StoreTest, TheCommitterYieldsTheCpuAfterALightCommitOnly) {
  ASSERT_EQ(::geteuid(), 0u) << "run the tests as root, as CI does: the committer's thread "
                                "sets its priority back only with the right to";
  EstimatorRegistry live({});
  ASSERT_TRUE(live.CreateTable(Config("a", {8192}, *FixedRule::Create(0.5))).ok());
  auto store = *EstimatorStore::Open({Path("db")});
  GroupCommitter::Options options;
  options.interval = absl::Milliseconds(2);
  GroupCommitter committer(&live, store.get(), options, nullptr);
  auto durable = [&committer] {
    absl::Notification done;
    committer.WhenDurable(committer.Ticket(), [&done](absl::Status) { done.Notify(); });
    return done.WaitForNotificationWithTimeout(absl::Seconds(30));
  };
  ASSERT_TRUE(durable());
  const id_t tid = ThreadNamed("ccbeta-commit");
  ASSERT_NE(tid, 0u) << "no thread named ccbeta-commit";
  const int base = ThreadNice::NiceOf(ThreadNice::CallingThread());
  ASSERT_LE(base, 9);
  // The value is set after the commit's callbacks ran: it settles within
  // a second, or the loop ends.
  auto settled = [tid](int want) {
    int now = ThreadNice::NiceOf(tid);
    for (int i = 0; i < 500 && now != want; ++i) {
      absl::SleepFor(absl::Milliseconds(2));
      now = ThreadNice::NiceOf(tid);
    }
    return now;
  };
  std::vector<uint64_t> keys(2048);
  for (size_t i = 0; i < keys.size(); ++i) keys[i] = 3 * i;
  const std::vector<double> values(keys.size(), 1.0);
  uint64_t seq = 0;
  for (int round = 0; round < 2; ++round) {
    ASSERT_TRUE(live.ApplyBatch("p", ++seq, "a", {5}, {1.0}, {}).ok());
    ASSERT_TRUE(durable());
    EXPECT_EQ(settled(base + 10), base + 10) << "after a commit of one update, round " << round;
    // One batch is applied whole, so its 2,048 entries are in one cut.
    ASSERT_TRUE(live.ApplyBatch("p", ++seq, "a", keys, values, {}).ok());
    ASSERT_TRUE(durable());
    EXPECT_EQ(settled(base), base) << "after a commit of 2,048 entries, round " << round;
  }
  ASSERT_TRUE(committer.Stop().ok());
}

// --- The entry log (schema version 4): a commit logs the entries it
// changed, the fold rewrites chunks round every table, old rows are deleted,
// and loading is exactly the last commit. ---

TableConfig CcConfig(const std::string& name, uint32_t entries) {
  return Config(name, {entries}, *CcBetaRule::Create({}));
}

// What the group committer does: a cut with the store's fold slice, written.
void Commit(EstimatorRegistry& live, EstimatorStore& store) {
  EstimatorRegistry::Cut cut;
  const uint32_t fold = store.fold_chunks(live.total_entries());
  live.TakeCut(cut, absl::Now(), store.fold_cursor(), fold, store.fold_per_change());
  if (cut.empty() && !store.upkeep_owed()) return;
  ASSERT_TRUE(store.Write(cut).ok());
  live.MarkDurable(cut);
}

// What a reader opening the file now loads (the writer's store still open).
std::unique_ptr<EstimatorRegistry> Reload(const std::string& path) {
  auto loaded = std::make_unique<EstimatorRegistry>(EstimatorRegistry::Limits{});
  EstimatorStore::Options o;
  o.path = path;
  o.read_only = true;
  absl::StatusOr<std::unique_ptr<EstimatorStore>> store = EstimatorStore::Open(o);
  EXPECT_TRUE(store.ok()) << store.status();
  if (store.ok()) {
    EXPECT_TRUE((*store)->LoadInto(*loaded).ok());
  }
  return loaded;
}

int64_t Count(const std::string& path, const std::string& sql) {
  auto db = Database::Open(path, {});
  return db.ok() ? db->get()->QueryInt(sql).value_or(-1) : -1;
}

// Sparse updates go to the log, a dense table's chunks go whole; at every
// point a reader loads exactly the last commit, the fold goes round, and
// the log stays near its bound (one sweep's records: kMinLogRecords here).
TEST_F(StoreTest, EveryCommitLoadsExactlyWhileTheLogStaysBounded) {
  const std::string path = Path("db");
  EstimatorRegistry live({});
  ASSERT_TRUE(live.CreateTable(CcConfig("big", 65536)).ok());  // 1024 chunks, sparse
  ASSERT_TRUE(live.CreateTable(CcConfig("small", 256)).ok());  // 4 chunks, dense
  auto store = *EstimatorStore::Open({path});
  uint64_t p = 0, q = 0;
  uint64_t most_records = 0;
  for (int commit = 1; commit <= 400; ++commit) {
    Scatter(live, "p", p, 10, "big", 65536);
    Scatter(live, "q", q, 16, "small", 256);
    Commit(live, *store);
    if (HasFatalFailure()) return;
    most_records = std::max(most_records, store->log_stats().records);
    if (commit % 50 == 0) {
      std::unique_ptr<EstimatorRegistry> loaded = Reload(path);
      ExpectSameRegistries(live, *loaded);
      EXPECT_EQ(loaded->LastApplied("p"), p);
    }
  }
  const EstimatorStore::LogStats stats = store->log_stats();
  // 400 commits of ~500 records: three sweeps of 65,536 records.
  EXPECT_GE(stats.sweeps, 2u);
  // One sweep's records, plus the sweep's last slice and a commit's trim
  // lag: measured 66,743.
  EXPECT_LE(most_records, kMinLogRecords * 5 / 4) << most_records;
  EXPECT_EQ(static_cast<int64_t>(stats.records) * 72,
            Count(path, "SELECT coalesce(sum(length(data)), 0) FROM log"));
  // The dense table never logged a record: its chunks went whole.
  EXPECT_EQ(Count(path, "SELECT count(*) FROM log WHERE table_id = 2"), 0);
  store.reset();
  std::unique_ptr<EstimatorRegistry> loaded = Reload(path);
  ExpectSameRegistries(live, *loaded);
}

// A reset's log_from: the table's rows from before it are never replayed.
TEST_F(StoreTest, ATablesRowsFromBeforeItsResetAreNotReplayed) {
  const std::string path = Path("db");
  EstimatorRegistry live({});
  ASSERT_TRUE(live.CreateTable(CcConfig("t", 65536)).ok());
  ASSERT_TRUE(live.CreateTable(CcConfig("u", 65536)).ok());
  auto store = *EstimatorStore::Open({path});
  uint64_t p = 0, q = 0;
  Scatter(live, "p", p, 10, "t", 65536);
  Scatter(live, "q", q, 10, "u", 65536);
  Commit(live, *store);
  ASSERT_TRUE(live.ResetTable("t").ok());
  Commit(live, *store);
  EXPECT_GT(Count(path, "SELECT count(*) FROM log WHERE table_id = 1"), 0);
  ExpectSameRegistries(live, *Reload(path));
  // Reset, then updated in the same commit.
  Scatter(live, "p", p, 3, "t", 65536);
  ASSERT_TRUE(live.ResetTable("t").ok());
  Scatter(live, "p", p, 2, "t", 65536);
  Commit(live, *store);
  ExpectSameRegistries(live, *Reload(path));
  EXPECT_EQ(live.GetTable("t")->total_updates, 100u);
}

// A log record the rule cannot have produced damages its table alone; a
// damaged table is never folded and its rows are kept, however long the
// others run, so it reloads as it was; its reset lets them go.
TEST_F(StoreTest, ADamagedTablesRowsAreKeptUntilItIsReset) {
  const std::string path = Path("db");
  uint64_t p = 0, q = 0;
  {
    EstimatorRegistry live({});
    ASSERT_TRUE(live.CreateTable(CcConfig("good", 65536)).ok());
    ASSERT_TRUE(live.CreateTable(CcConfig("bad", 65536)).ok());
    auto store = *EstimatorStore::Open({path});
    Scatter(live, "p", p, 10, "good", 65536);
    Scatter(live, "q", q, 10, "bad", 65536);
    Commit(live, *store);
  }
  {  // A NaN estimate in the first record of "bad"'s row.
    auto db = *Database::Open(path, {});
    auto read = *db->Prepare("SELECT id, data FROM log WHERE table_id = 2");
    ASSERT_TRUE(*read.Step());
    const int64_t id = read.ColumnInt(0);
    std::vector<uint8_t> data(read.ColumnBlob(1).begin(), read.ColumnBlob(1).end());
    const double nan = std::nan("");
    std::memcpy(data.data() + 8, &nan, sizeof nan);
    auto write = *db->Prepare("UPDATE log SET data = ? WHERE id = ?");
    ASSERT_TRUE(write.BindBlob(0, data).ok());
    ASSERT_TRUE(write.BindInt(1, id).ok());
    ASSERT_TRUE(write.Run().ok());
  }
  EstimatorRegistry live({});
  auto store = *EstimatorStore::Open({path});
  ASSERT_TRUE(store->LoadInto(live).ok());
  ASSERT_NE(live.GetTable("bad")->damage, "");
  EXPECT_EQ(live.GetTable("good")->damage, "");
  const std::vector<EntryState> bad = *live.Read("bad", 0, 65536);
  for (int commit = 0; commit < 400; ++commit) {
    Scatter(live, "p", p, 10, "good", 65536);
    Commit(live, *store);
  }
  EXPECT_GE(store->log_stats().sweeps, 2u);
  {
    std::unique_ptr<EstimatorRegistry> loaded = Reload(path);
    ExpectSameRegistries(live, *loaded);
    const std::vector<EntryState> again = *loaded->Read("bad", 0, 65536);
    EXPECT_EQ(std::memcmp(bad.data(), again.data(), bad.size() * sizeof(EntryState)), 0);
    EXPECT_NE(loaded->GetTable("bad")->damage, "");
  }
  EXPECT_GT(Count(path, "SELECT count(*) FROM log WHERE table_id = 2"), 0);
  ASSERT_TRUE(live.ResetTable("bad").ok());
  Commit(live, *store);
  Scatter(live, "p", p, 1, "good", 65536);
  Commit(live, *store);
  EXPECT_EQ(Count(path, "SELECT count(*) FROM log WHERE table_id = 2"), 0);
  ExpectSameRegistries(live, *Reload(path));
}

// A chunk row of `states` at `key`, by `put` (an INSERT of key, data).
void PutChunkRow(Statement& put, int64_t key, const std::vector<EntryState>& states) {
  put.Reset();
  ASSERT_TRUE(put.BindInt(0, key).ok());
  ASSERT_TRUE(put.BindBlob(1, {reinterpret_cast<const uint8_t*>(states.data()),
                               states.size() * sizeof(EntryState)})
                  .ok());
  ASSERT_TRUE(put.Run().ok());
}

// A version 3 database (chunks only) opens, keeps its entries, and logs
// from then on.
TEST_F(StoreTest, AVersionThreeDatabaseIsMigratedAndKeepsItsChunks) {
  const std::string path = Path("v3.db");
  EstimatorRegistry reference({});
  ASSERT_TRUE(reference.CreateTable(CcConfig("q", 128)).ok());
  uint64_t p = 0;
  Scatter(reference, "p", p, 4, "q", 128);
  {
    auto db = *Database::Open(path, {});
    ASSERT_TRUE(db->Exec(absl::StrCat(kVersionOneTablesAndChunks, R"sql(
      ALTER TABLE tables ADD COLUMN params TEXT;
      CREATE TABLE producers(producer_id TEXT PRIMARY KEY, last_seq INTEGER NOT NULL,
                             last_active INTEGER) WITHOUT ROWID;
      INSERT INTO tables VALUES(1, 'q', '128', 'ccbeta', 0.9, 0.01, 1, 'sign', 'cc', NULL, 0.5,
                                'test table ''q''', 200, NULL);
      INSERT INTO producers VALUES('p', 4, NULL);
      PRAGMA application_id=1667449428;
      PRAGMA user_version=3;)sql"))
                    .ok());
    auto put = *db->Prepare("INSERT INTO chunks VALUES(?, ?)");
    for (uint32_t chunk = 0; chunk < 2; ++chunk) {
      PutChunkRow(put, (int64_t{1} << 32) | chunk, *reference.Read("q", chunk * 64, 64));
    }
  }
  EstimatorRegistry live({});
  auto store = *EstimatorStore::Open({path});
  ASSERT_TRUE(store->LoadInto(live).ok());
  ExpectSameRegistries(reference, live);
  // Three sparse batches: logged (each changes under half of a chunk).
  for (int i = 0; i < 3; ++i) {
    const uint64_t key = 7 + i * 50;
    const double value = 0.25;
    ASSERT_TRUE(live.ApplyBatch("p", ++p, "q", {&key, 1}, {&value, 1}, {}).ok());
    ASSERT_TRUE(reference.ApplyBatch("p", p, "q", {&key, 1}, {&value, 1}, {}).ok());
    Commit(live, *store);
  }
  EXPECT_GT(Count(path, "SELECT count(*) FROM log"), 0);
  ExpectSameRegistries(reference, *Reload(path));
  EXPECT_EQ(Count(path, "PRAGMA user_version"), 4);
}

// A burst logged faster than it is folded takes the log past its bound:
// commits of ~17,000 records each into 65,536 entries (bound: kLogFraction
// of them), each folding the share of the one before. Then nothing changes, and
// a committer started on that store goes on folding and deleting rows,
// idle, until the log is back under its bound.
TEST_F(StoreTest, AfterABurstTheIdleCommitterBringsTheLogBackUnderItsBound) {
  const std::string path = Path("db");
  EstimatorRegistry live({});
  ASSERT_TRUE(live.CreateTable(CcConfig("t", 65536)).ok());
  EstimatorStore::Options o;
  o.path = path;
  o.min_log_records = 1;
  auto store = *EstimatorStore::Open(o);
  const int64_t bound = static_cast<int64_t>(kLogFraction * 65536);
  auto logged = [&] { return Count(path, "SELECT coalesce(sum(length(data)), 0) / 72 FROM log"); };
  uint64_t p = 0;
  for (int burst = 0; burst < 8 && logged() <= bound; ++burst) {
    Scatter(live, "p", p, 400, "t", 65536);
    Commit(live, *store);
  }
  ASSERT_GT(logged(), bound) << "the burst never took the log past its bound: this tests nothing";
  ASSERT_TRUE(store->upkeep_owed());
  {
    GroupCommitter::Options co;
    co.interval = absl::Milliseconds(20);
    GroupCommitter committer(&live, store.get(), co, nullptr);
    int64_t now = logged();
    for (int i = 0; i < 200 && now > bound; ++i) {
      absl::SleepFor(absl::Milliseconds(50));
      now = logged();
    }
    EXPECT_LE(now, bound) << "the log stayed at " << now << " records, past its bound";
    ASSERT_TRUE(committer.Stop().ok());
  }
  EXPECT_GE(store->log_stats().sweeps, 1u);
  store.reset();
  ExpectSameRegistries(live, *Reload(path));
}

// The page size is chosen for a database created, and an existing one keeps
// its own.
TEST_F(StoreTest, ThePageSizeIsSetForANewDatabaseOnly) {
  EstimatorStore::Options o;
  o.path = Path("db");
  o.page_size = 65536;
  { auto store = *EstimatorStore::Open(o); }
  EXPECT_EQ(Count(o.path, "PRAGMA page_size"), 65536);
  o.page_size = 4096;
  {
    auto store = *EstimatorStore::Open(o);
    EstimatorRegistry live({});
    ASSERT_TRUE(live.CreateTable(CcConfig("t", 1024)).ok());
    uint64_t p = 0;
    Scatter(live, "p", p, 4, "t", 1024);
    Commit(live, *store);
    ExpectSameRegistries(live, *Reload(o.path));
  }
  EXPECT_EQ(Count(o.path, "PRAGMA page_size"), 65536);
}

// --- A file whose log ids were altered (the outsider review of the entry
// log): before, each of these lost acknowledged updates after the restart.
// ---

// Two tables, committed so that chunks were written whole (log_from past 1)
// and records are logged; closed.
void FillForAlteration(const std::string& path) {
  EstimatorRegistry live({});
  ASSERT_TRUE(live.CreateTable(CcConfig("t", 4096)).ok());
  ASSERT_TRUE(live.CreateTable(CcConfig("u", 4096)).ok());
  auto store = *EstimatorStore::Open({path});
  uint64_t p = 0, q = 0;
  for (int commit = 0; commit < 6; ++commit) {
    Scatter(live, "p", p, commit == 3 ? 80 : 2, "t", 4096);
    Scatter(live, "q", q, 2, "u", 4096);
    Commit(live, *store);
  }
}

// FillForAlteration, then `alteration` run on the file, checkpointed: its
// bytes, for a refusal to leave as they are.
std::string FilledAndAltered(const std::string& path, const std::string& alteration) {
  FillForAlteration(path);
  auto db = *Database::Open(path, {});
  EXPECT_TRUE(db->Exec(alteration).ok()) << alteration;
  EXPECT_TRUE(db->Exec("PRAGMA wal_checkpoint(TRUNCATE)").ok());
  return ReadAll(path);
}

// Opening `path` is refused, writable or read-only, saying `why`; the file
// is still `before`.
void ExpectRefusedUnchanged(const std::string& path, const std::string& before,
                            absl::string_view why) {
  for (bool read_only : {false, true}) {
    EstimatorStore::Options o;
    o.path = path;
    o.read_only = read_only;
    absl::StatusOr<std::unique_ptr<EstimatorStore>> store = EstimatorStore::Open(o);
    EXPECT_EQ(store.status().code(), absl::StatusCode::kFailedPrecondition) << store.status();
    EXPECT_NE(store.status().message().find(why), absl::string_view::npos) << store.status();
  }
  EXPECT_EQ(ReadAll(path), before);
}

// Ids no ccbetad writes refuse the file unchanged: log ids past 2^62 - 1
// (counting on from there wrapped negative) or below 1, table ids past
// 2^32 - 1 (a chunk's key, id << 32 | chunk, would be another table's; one
// table's updates overwrote another's chunk). A total out of range damages
// its table alone (counted on, it wrapped negative).
TEST_F(StoreTest, IdsOutOfRangeAreRefusedAndATotalOutOfRangeDamagesItsTableOnly) {
  const std::vector<std::string> refused = {
      "UPDATE log SET id = 9223372036854775000 WHERE id = (SELECT max(id) FROM log)",
      "UPDATE log SET id = 4611686018427387904 WHERE id = (SELECT max(id) FROM log)",
      "UPDATE log SET id = -5 WHERE id = (SELECT min(id) FROM log)",
      "UPDATE sqlite_sequence SET seq = 9223372036854775807 WHERE name = 'log'",
      "UPDATE sqlite_sequence SET seq = -2 WHERE name = 'log'",
      "UPDATE tables SET id = 4294967297 WHERE name = 'u'",
      "UPDATE tables SET id = 0 WHERE name = 'u'",
      "UPDATE sqlite_sequence SET seq = 4294967296 WHERE name = 'tables'",
  };
  int n = 0;
  for (const std::string& alteration : refused) {
    SCOPED_TRACE(alteration);
    const std::string path = Path("db" + std::to_string(n++));
    ExpectRefusedUnchanged(path, FilledAndAltered(path, alteration), "out of range");
  }
  // The second outsider's too: values of another type, which SQLite reads
  // as 0 without a word (a chunk's log_from 'abc' replayed older records
  // over it; k NULL made another rule), and a name that is not UTF-8 (every
  // listing failed). The last two are unreadable: deleted, not reset.
  const std::vector<std::pair<std::string, bool>> damaging = {
      {"UPDATE tables SET total_updates = -5 WHERE name = 't'", true},
      {"UPDATE tables SET total_updates = 9223372036854775807 WHERE name = 't'", true},
      {"UPDATE tables SET total_updates = 'many' WHERE name = 't'", true},
      {"UPDATE tables SET log_from = 'abc' WHERE name = 't'", true},
      {"UPDATE chunks SET log_from = x'00' WHERE key = (SELECT max(key) FROM chunks "
       "WHERE key >> 32 = 1)",
       true},
      {"UPDATE tables SET k = NULL WHERE name = 't'", false},
      {"UPDATE tables SET name = x'ff00fe' WHERE name = 't'", false},
      // Session 16's outsider: a log row of no records was taken for one
      // (its updates gone without a word); text of a record's size would
      // have been read as one.
      {"UPDATE log SET data = x'' WHERE id = (SELECT max(id) FROM log WHERE table_id = 1)", true},
      {"UPDATE log SET data = printf('%072d', 0) WHERE id = (SELECT max(id) FROM log "
       "WHERE table_id = 1)",
       true},
  };
  for (const auto& [alteration, resettable] : damaging) {
    SCOPED_TRACE(alteration);
    const std::string path = Path("db" + std::to_string(n++));
    FilledAndAltered(path, alteration);
    EstimatorRegistry live({});
    auto store = *EstimatorStore::Open({path});
    ASSERT_TRUE(store->LoadInto(live).ok());
    const std::vector<TableInfo> tables = live.ListTables();
    ASSERT_EQ(tables.size(), 2u);
    EXPECT_NE(tables[0].damage, "");
    EXPECT_TRUE(IsUtf8(tables[0].config.name)) << tables[0].config.name;
    EXPECT_EQ(live.GetTable("u")->damage, "");
    // The other table goes on, and so does "t" once reset or deleted.
    uint64_t q = live.LastApplied("q"), p = live.LastApplied("p");
    Scatter(live, "q", q, 2, "u", 4096);
    if (resettable) {
      ASSERT_TRUE(live.ResetTable("t").ok());
      Scatter(live, "p", p, 2, "t", 4096);
    } else {
      ASSERT_TRUE(live.DeleteTable(tables[0].config.name).ok());
    }
    Commit(live, *store);
    ExpectSameRegistries(live, *Reload(path));
  }
}

// The third outsider's: a log row's table id as text ('2abc' read as 2
// replayed one table's records into another) and a producer's last_seq as
// text (read as 0, its earlier batches would be applied again) refuse the
// load, DataLoss (ccbetad exits 2), and the file is left as it was.
TEST_F(StoreTest, TextWhereALogRowsTableOrAProducersSeqBelongsRefusesTheLoad) {
  int n = 0;
  for (const char* alteration : {"UPDATE log SET table_id = '2abc' WHERE table_id = 1",
                                 "UPDATE producers SET last_seq = 'x' WHERE producer_id = 'q'"}) {
    SCOPED_TRACE(alteration);
    const std::string path = Path("db" + std::to_string(n++));
    const std::string before = FilledAndAltered(path, alteration);
    {
      EstimatorRegistry live({});
      auto store = *EstimatorStore::Open({path});
      const absl::Status loaded = store->LoadInto(live);
      EXPECT_EQ(loaded.code(), absl::StatusCode::kDataLoss) << loaded;
      EXPECT_NE(loaded.message().find("is not an integer"), absl::string_view::npos) << loaded;
    }
    EXPECT_EQ(ReadAll(path), before);
  }
}

// Whatever in-range log ids and log_from values a file holds, they load as
// what they mean (a log_from below every id applies to every record, one
// above every id to none), undamaged, and a writer stores them so that no
// new record is older than the chunk it updates and the server never
// counts on to ids its next start would refuse: log ids near their end are
// renumbered, a log_from above them all stored as the next id. Before, a
// table's log_from at 2^62 - 10 (or a log id at 2^62 - 1) was accepted, the
// commits after it wrote ids past 2^62, and the next start refused every
// table.
TEST_F(StoreTest, AlteredLogIdsNeverLoseNewRecordsNorLeadToAFileTheNextStartRefuses) {
  const std::vector<std::string> alterations = {
      // Session 14's outsider: a chunk's log_from above every log id, and
      // new records were skipped at the next load;
      "UPDATE chunks SET log_from = (SELECT max(id) FROM log) + 1000",
      // a table's: it loaded empty, and new updates vanished;
      "UPDATE tables SET log_from = (SELECT max(id) FROM log) + 1000",
      // an empty log and no sequence: ids counted from 1 again, below the
      // chunks' log_from. Session 15's: near 2^62.
      "DELETE FROM log; DELETE FROM sqlite_sequence WHERE name = 'log'",
      "DELETE FROM log; UPDATE sqlite_sequence SET seq = 1 WHERE name = 'log'",
      "UPDATE tables SET log_from = 4611686018427387894 WHERE name = 't'",
      "UPDATE chunks SET log_from = 4611686018427387904 WHERE key = "
      "(SELECT max(key) FROM chunks WHERE key >> 32 = 1)",
      "UPDATE log SET id = 4611686018427387903 WHERE id = (SELECT max(id) FROM log)",
      "UPDATE log SET id = id + 3458764513820540928",  // every id past 2^61
      "UPDATE tables SET log_from = -1 WHERE name = 't'",
      "UPDATE chunks SET log_from = -7 WHERE key = (SELECT max(key) FROM chunks "
      "WHERE key >> 32 = 1)",
  };
  int n = 0;
  for (const std::string& alteration : alterations) {
    SCOPED_TRACE(alteration);
    const std::string path = Path("db" + std::to_string(n++));
    FilledAndAltered(path, alteration);
    ASSERT_GT(Count(path, "SELECT count(*) FROM chunks WHERE log_from > 1"), 0)
        << "no chunk written whole after the first commit: this tests nothing";
    const std::unique_ptr<EstimatorRegistry> as_altered = Reload(path);
    EstimatorRegistry live({});
    {
      auto store = *EstimatorStore::Open({path});
      ASSERT_TRUE(store->LoadInto(live).ok());
      ExpectSameRegistries(*as_altered, live);
      EXPECT_EQ(live.GetTable("t")->damage, "");
      uint64_t p = live.LastApplied("p"), q = live.LastApplied("q");
      for (int commit = 0; commit < 20; ++commit) {
        Scatter(live, "p", p, 2, "t", 4096);
        Scatter(live, "q", q, 2, "u", 4096);
        Commit(live, *store);
      }
    }
    EXPECT_LT(Count(path, "SELECT max(id) FROM log"), 1000);
    EstimatorRegistry again({});
    absl::StatusOr<std::unique_ptr<EstimatorStore>> store = EstimatorStore::Open({path});
    ASSERT_TRUE(store.ok()) << store.status();
    ASSERT_TRUE((*store)->LoadInto(again).ok());
    ExpectSameRegistries(live, again);
  }
}

// A file whose tables are not those its version says (the version set
// back, a table dropped or a column gone) is refused unchanged; before,
// the migration or the first commit failed as an unexpected error (ccbetad
// exit 1: a restart loop). A table of the file's own is its business.
TEST_F(StoreTest, AFileWhoseTablesAreNotItsVersionsIsRefusedUnchanged) {
  const std::vector<std::string> alterations = {
      "PRAGMA user_version=3",
      "PRAGMA user_version=1",
      "DROP TABLE fold",
      "DROP TABLE log",
      "ALTER TABLE chunks DROP COLUMN log_from",
      "ALTER TABLE tables ADD COLUMN colour TEXT",
      // The outsider's: a trigger that deleted each log row lost
      // acknowledged updates; a unique index on a log column failed every
      // commit (exit 3 at every restart). Any index of ccbeta's tables
      // that its schema lacks is refused.
      "CREATE TRIGGER forget AFTER INSERT ON log BEGIN DELETE FROM log WHERE id = NEW.id; END",
      "CREATE INDEX by_table ON log(table_id)",
      // The tables without UNIQUE names (its index is part of the schema):
      // a second row of one name took every table down.
      "CREATE TABLE copy AS SELECT * FROM tables; DROP TABLE tables; "
      "CREATE TABLE tables(id INTEGER PRIMARY KEY AUTOINCREMENT, name TEXT NOT NULL, "
      "shape TEXT NOT NULL, rule TEXT NOT NULL, k REAL, min_beta REAL, max_beta REAL, "
      "normalisation TEXT, weighting TEXT, beta REAL, initial_estimate REAL NOT NULL, "
      "description TEXT NOT NULL, total_updates INTEGER NOT NULL, params TEXT, "
      "log_from INTEGER NOT NULL DEFAULT 0); INSERT INTO tables SELECT * FROM copy; "
      "DROP TABLE copy; INSERT INTO tables SELECT 9, name, shape, rule, k, min_beta, max_beta, "
      "normalisation, weighting, beta, initial_estimate, description, total_updates, params, "
      "log_from FROM tables WHERE name = 'u'",
  };
  int n = 0;
  for (const std::string& alteration : alterations) {
    SCOPED_TRACE(alteration);
    const std::string path = Path("db" + std::to_string(n++));
    ExpectRefusedUnchanged(path, FilledAndAltered(path, alteration),
                           "not those of its schema version");
  }
  // The third outsider's: a table's statement rewritten (writable_schema)
  // with a constraint a commit breaks made every commit fail, exit 3 at
  // every restart; so would a column's type or NOT NULL changed. The names
  // are all there: the statements, word for word, are what is refused.
  const std::vector<std::string> rewritten = {
      "UPDATE sqlite_schema SET sql = replace(sql, 'data BLOB NOT NULL)', "
      "'data BLOB NOT NULL, CHECK(id < 1000000))') WHERE name = 'log'",
      "UPDATE sqlite_schema SET sql = replace(sql, 'data BLOB NOT NULL', 'data TEXT') "
      "WHERE name = 'chunks'",
      "UPDATE sqlite_schema SET sql = replace(sql, 'last_seq INTEGER NOT NULL', "
      "'last_seq INTEGER') WHERE name = 'producers'",
      // Session 16's outsider: with white space removed before comparing,
      // one space less passed, and "INTEGERPRIMARY KEY" is a type, no key
      // (every start exited 1); "BLOBNOT NULL" still means NOT NULL, but
      // is no statement of ours.
      "UPDATE sqlite_schema SET sql = replace(sql, 'key INTEGER PRIMARY KEY', "
      "'key INTEGERPRIMARY KEY') WHERE name = 'chunks'",
      "UPDATE sqlite_schema SET sql = replace(sql, 'BLOB NOT NULL', 'BLOBNOT NULL') "
      "WHERE name = 'log'",
  };
  for (const std::string& alteration : rewritten) {
    SCOPED_TRACE(alteration);
    const std::string path = Path("db" + std::to_string(n++));
    const std::string before = FilledAndAltered(
        path, absl::StrCat("PRAGMA writable_schema=1; ", alteration, "; PRAGMA writable_schema=0"));
    ASSERT_EQ(Database::Open(path, {}).value()->QueryText("PRAGMA quick_check").value_or("?"),
              "ok");
    ExpectRefusedUnchanged(path, before, "is not that of its schema version 4");
  }
  // Refused with its write-ahead log beside it: neither file changes (a
  // refused file's log was copied in when the connection closed).
  {
    const std::string path = Path("wal");
    FillForAlteration(path);
    auto db = *Database::Open(path, {});
    ASSERT_TRUE(db->Exec("DROP TABLE fold").ok());
    ASSERT_TRUE(fs::exists(path + "-wal"));
    fs::copy_file(path, Path("wal-copy"));
    fs::copy_file(path + "-wal", Path("wal-copy-wal"));
    const std::string main = ReadAll(Path("wal-copy")), wal = ReadAll(Path("wal-copy-wal"));
    EXPECT_EQ(EstimatorStore::Open({Path("wal-copy")}).status().code(),
              absl::StatusCode::kFailedPrecondition);
    EXPECT_EQ(ReadAll(Path("wal-copy")), main);
    EXPECT_EQ(ReadAll(Path("wal-copy-wal")), wal);
  }
  // A table, index or view of the file's own, names in another case.
  const std::string path = Path("own");
  FillForAlteration(path);
  ASSERT_TRUE((*Database::Open(path, {}))
                  ->Exec("CREATE TABLE notes(line TEXT); CREATE INDEX by_line ON notes(line); "
                         "CREATE VIEW sizes AS SELECT key, length(data) FROM chunks; "
                         "ALTER TABLE chunks RENAME COLUMN log_from TO LOG_FROM")
                  .ok());
  EXPECT_TRUE(EstimatorStore::Open({path}).ok());
}

// Chunk rows under an id no table had (an altered file) are not taken for a
// table created with that id later: it served them at the next load.
TEST_F(StoreTest, ATableCreatedLaterDoesNotTakeStrayChunkRows) {
  const std::string path = Path("db");
  FillForAlteration(path);
  {
    auto db = *Database::Open(path, {});
    auto put = *db->Prepare("INSERT INTO chunks(key, data, log_from) VALUES(?, ?, 0)");
    std::vector<EntryState> stray(64);
    for (EntryState& e : stray) {
      e.estimate = 666;
      e.count = 5;
    }
    PutChunkRow(put, int64_t{3} << 32, stray);  // table 3: the next one
  }
  EstimatorRegistry live({});
  auto store = *EstimatorStore::Open({path});
  ASSERT_TRUE(store->LoadInto(live).ok());
  ASSERT_TRUE(live.CreateTable(CcConfig("fresh", 64)).ok());
  ASSERT_EQ(live.GetTable("fresh")->id, 3u);
  const uint64_t key = 5;
  const double value = 1;
  ASSERT_TRUE(live.ApplyBatch("r", 1, "fresh", {&key, 1}, {&value, 1}, {}).ok());
  Commit(live, *store);
  ExpectSameRegistries(live, *Reload(path));
}

}  // namespace
}  // namespace ccbeta::store
