// A real ccbetad process, killed with SIGKILL at random moments while several
// producers stream into several tables, restarted each time on the same
// database while the producers' UpdateStreams (and one LockstepStream, a
// learner that waits for each result) reconnect and resend. At the
// end every table must equal an in-process replay of the same returns, bit
// for bit (invariants 2-4 of DESIGN.md), and every batch's result must have
// reached its producer exactly once.
//
// Each entry belongs to one producer (key % kProducers), so the final state
// does not depend on how the producers interleave.

#include <signal.h>

#include <atomic>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <random>
#include <thread>

#include "absl/strings/str_cat.h"
#include "client/client.h"
#include "core/registry.h"
#include "gtest/gtest.h"
#include "tests/support/daemon_process.h"
#include "tests/support/scan_all.h"
#include "tests/support/table_spec.h"

#ifndef CCBETAD_PATH
#error "CCBETAD_PATH must name the ccbetad binary"
#endif

namespace ccbeta {
namespace {

namespace fs = std::filesystem;

constexpr int kProducers = 4;  // the last one in lockstep
constexpr int kBatchesPerProducer = 400;
constexpr int kBatchSize = 48;

struct Batch {
  std::string table;
  std::vector<uint64_t> keys;
  std::vector<double> values;
};

// Producer p's batch j (1-based), the same every time it is asked for.
Batch MakeBatch(int p, int j) {
  std::mt19937_64 rng(static_cast<uint64_t>(p) * 1000003u + static_cast<uint64_t>(j));
  Batch b;
  const bool table_a = j % 3 != 0;
  b.table = table_a ? "a" : "b";
  const uint64_t entries = table_a ? 512 * 4 : 1000;
  for (int i = 0; i < kBatchSize; ++i) {
    uint64_t key = rng() % entries;
    key -= key % kProducers;
    key += static_cast<uint64_t>(p);
    if (key >= entries) key -= kProducers;
    b.keys.push_back(key);
    // A noisy step, so ccBeta's beta moves over its whole range.
    b.values.push_back((j > kBatchesPerProducer / 2 ? 1.0 : 0.0) +
                       static_cast<double>(rng() >> 11) * 0x1.0p-53 - 0.5);
  }
  return b;
}

uint64_t Bits(double d) {
  uint64_t b;
  std::memcpy(&b, &d, sizeof b);
  return b;
}

v1::Table Spec(const std::string& name, std::vector<uint32_t> shape, bool fixed) {
  v1::Table t = testing::Spec(name, shape);
  if (fixed) t.mutable_rule()->mutable_fixed()->set_beta(0.2);
  return t;
}

class CrashTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::path(::testing::TempDir()) / ("crash_" + std::to_string(::getpid()));
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    target_ = "unix:" + (dir_ / "sock").string();
  }
  void TearDown() override { fs::remove_all(dir_); }

  std::unique_ptr<testing::DaemonProcess> Daemon() {
    return std::make_unique<testing::DaemonProcess>(
        CCBETAD_PATH, std::vector<std::string>{"--listen=" + target_,
                                               "--db=" + (dir_ / "ccbeta.db").string(),
                                               "--commit_interval=2ms"});
  }

  fs::path dir_;
  std::string target_;
};

TEST_F(CrashTest, KilledAtRandomMomentsLosesNothingAndAppliesNothingTwice) {
  auto daemon = Daemon();
  ASSERT_TRUE(daemon->Start());
  ASSERT_TRUE(daemon->WaitServing(target_, absl::Seconds(30)));
  auto client = Client::Connect(target_);
  ASSERT_TRUE(client->CreateTable(Spec("a", {512, 4}, false)).ok());
  ASSERT_TRUE(client->CreateTable(Spec("b", {1000}, true)).ok());

  std::atomic<int> finished{0};
  std::atomic<int> delivered[kProducers] = {};
  std::atomic<int> lost_results{0}, errors{0};
  std::atomic<uint64_t> lockstep_resent{0};
  std::vector<std::thread> producers;
  for (int p = 0; p < kProducers; ++p) {
    producers.emplace_back([&, p] {
      // Each producer has its own channel, as a separate learner would.
      auto own = Client::Connect(target_);
      if (p == kProducers - 1) {
        LockstepStream::Options o;
        o.producer_id = "learner-" + std::to_string(p);
        o.initial_backoff = absl::Milliseconds(5);
        o.max_backoff = absl::Milliseconds(200);
        auto stream = LockstepStream::Open(own.get(), o);
        ASSERT_TRUE(stream.ok());
        for (int j = 1; j <= kBatchesPerProducer; ++j) {
          const Batch b = MakeBatch(p, j);
          absl::StatusOr<UpdateStream::Result> r = (*stream)->Apply(b.table, b.keys, b.values);
          ASSERT_TRUE(r.ok()) << "lockstep batch " << j << ": " << r.status();
          ASSERT_EQ(r->estimates.size(), b.keys.size());
          if (r->result_lost) ++lost_results;
          ++delivered[p];
          absl::SleepFor(absl::Milliseconds(4));
        }
        EXPECT_TRUE((*stream)->Sync().ok());
        lockstep_resent = (*stream)->resent();
        ++finished;
        return;
      }
      UpdateStream::Options o;
      o.producer_id = "learner-" + std::to_string(p);
      o.max_retained_batches = 64;
      o.initial_backoff = absl::Milliseconds(5);
      o.max_backoff = absl::Milliseconds(200);
      std::vector<int> seen(kBatchesPerProducer + 1, 0);
      absl::Mutex seen_mu;
      auto stream = UpdateStream::Open(own->stub(), o, [&](const UpdateStream::Result& r) {
        if (!r.status.ok()) ++errors;
        if (r.result_lost) ++lost_results;
        absl::MutexLock lock(&seen_mu);
        if (r.batch_id <= static_cast<uint64_t>(kBatchesPerProducer)) ++seen[r.batch_id];
        ++delivered[p];
      });
      ASSERT_TRUE(stream.ok());
      for (int j = 1; j <= kBatchesPerProducer; ++j) {
        const Batch b = MakeBatch(p, j);
        ASSERT_TRUE((*stream)->AddBatch(b.table, b.keys, b.values).ok());
        absl::SleepFor(absl::Milliseconds(4));  // a learner's pace, so kills land mid-stream
      }
      EXPECT_TRUE((*stream)->Drain(absl::Seconds(120), /*durable=*/true).ok());
      absl::MutexLock lock(&seen_mu);
      for (int j = 1; j <= kBatchesPerProducer; ++j) {
        EXPECT_EQ(seen[j], 1) << "producer " << p << " batch " << j;
      }
      ++finished;
    });
  }

  // The killer: SIGKILL at random moments while the producers run.
  std::mt19937 rng(20261213);
  int kills = 0;
  while (finished.load() < kProducers && kills < 12) {
    absl::SleepFor(absl::Milliseconds(std::uniform_int_distribution<int>(30, 250)(rng)));
    if (finished.load() == kProducers) break;
    daemon->Kill();
    ++kills;
    daemon = Daemon();
    ASSERT_TRUE(daemon->Start());
    ASSERT_TRUE(daemon->WaitServing(target_, absl::Seconds(30)))
        << "restart " << kills << ": the ccbetad "
        << (daemon->Exited() ? absl::StrCat("exited ", daemon->last_exit_code())
                             : std::string("runs but does not answer"));
  }
  for (std::thread& t : producers) t.join();
  EXPECT_EQ(errors.load(), 0);
  EXPECT_GE(kills, 3) << "the producers finished before the server was killed enough";

  // The replay: the same returns, in each producer's order, in process.
  EstimatorRegistry replay({});
  TableConfig a, b;
  a.name = "a";
  a.shape = {512, 4};
  b.name = "b";
  b.shape = {1000};
  b.rule = *FixedRule::Create(0.2);
  ASSERT_TRUE(replay.CreateTable(a).ok());
  ASSERT_TRUE(replay.CreateTable(b).ok());
  for (int p = 0; p < kProducers; ++p) {
    for (int j = 1; j <= kBatchesPerProducer; ++j) {
      const Batch batch = MakeBatch(p, j);
      ASSERT_TRUE(replay.ApplyBatch("p" + std::to_string(p), j, batch.table, batch.keys,
                                    batch.values, {})
                      .ok());
    }
  }

  // Once more across a clean restart: what the server holds is on disk.
  client.reset();
  EXPECT_EQ(daemon->Stop(), 0);
  daemon = Daemon();
  ASSERT_TRUE(daemon->Start());
  ASSERT_TRUE(daemon->WaitServing(target_, absl::Seconds(30)));
  client = Client::Connect(target_);
  for (const char* table : {"a", "b"}) {
    const TableInfo info = *replay.GetTable(table);
    const std::vector<EntryState> want = *replay.Read(table, 0, info.entries);
    const std::vector<v1::Entry> got = testing::ScanAll(*client, table);
    ASSERT_EQ(got.size(), want.size());
    int different = 0;
    for (size_t k = 0; k < want.size(); ++k) {
      const v1::Entry& g = got[k];
      const bool same = Bits(want[k].estimate) == Bits(g.estimate()) &&
                        Bits(want[k].beta) == Bits(g.beta()) && Bits(want[k].cc) == Bits(g.cc()) &&
                        Bits(want[k].variance) == Bits(g.variance()) &&
                        want[k].count == g.count();
      if (!same && ++different <= 5) {
        ADD_FAILURE() << table << " key " << k << ": server count " << g.count() << " estimate "
                      << g.estimate() << ", replay count " << want[k].count << " estimate "
                      << want[k].estimate;
      }
    }
    EXPECT_EQ(different, 0) << table;
    EXPECT_EQ(client->GetTable(table)->total_updates(), info.total_updates) << table;
  }
  std::printf("crash test: %d kills, %d producers x %d batches x %d updates, %d results "
              "lost with a connection (applied, reported once), %llu lockstep batches resent "
              "after a crash lost them, 0 lost, 0 applied twice\n",
              kills, kProducers, kBatchesPerProducer, kBatchSize, lost_results.load(),
              static_cast<unsigned long long>(lockstep_resent.load()));
  EXPECT_EQ(daemon->Stop(), 0);
}

TEST_F(CrashTest, RefusesACorruptDatabaseWithExitCode2AndLeavesIt) {
  const std::string path = (dir_ / "ccbeta.db").string();
  { std::ofstream(path) << "SQLite format 3 is what this file pretends to be, but it is not"; }
  std::ifstream in(path, std::ios::binary);
  const std::string before((std::istreambuf_iterator<char>(in)), {});
  auto daemon = Daemon();
  ASSERT_TRUE(daemon->Start());
  EXPECT_EQ(daemon->Wait(), 2);
  std::ifstream again(path, std::ios::binary);
  EXPECT_EQ(std::string((std::istreambuf_iterator<char>(again)), {}), before);
}

}  // namespace
}  // namespace ccbeta
