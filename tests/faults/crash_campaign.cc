// ccbeta-crash-campaign: many rounds of SIGKILL against a real ccbetad while
// several producers stream into several tables.
//
//   ccbeta-crash-campaign --ccbetad=build/server/ccbetad --rounds=60 [--seed=N]
//
// Three producers stream with UpdateStream and one learner with
// LockstepStream, into three tables (ccBeta, fixed beta, 1/n), for the whole
// campaign. Each round waits a random moment, kills ccbetad with SIGKILL, and
// then, with the server dead, checks the database file it left:
//  - `PRAGMA integrity_check` is ok;
//  - every producer's persisted seq is at least the durable_seq it was told
//    (nothing acknowledged is lost), and never goes back;
//  - every table equals, bit for bit, an in-process replay of exactly each
//    producer's batches 1..persisted seq (nothing applied twice, nothing
//    half applied).
// Then it restarts ccbetad on the same file and the producers resume. At the
// end the producers drain, ccbetad stops cleanly, and the tables must equal
// the replay of every batch sent. Prints the totals; exits 1 on any failure.
//
// Each entry belongs to one producer (key % producers), so the state does not
// depend on how producers interleave.

#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cinttypes>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/strings/str_cat.h"
#include "client/client.h"
#include "core/registry.h"
#include "server/store/estimator_store.h"
#include "server/store/sqlite.h"
#include "tests/support/daemon_process.h"
#include "tests/support/table_spec.h"

ABSL_FLAG(std::string, ccbetad, "", "the ccbetad binary");
ABSL_FLAG(int, rounds, 5, "kills (each followed by a check of the database and a restart)");
ABSL_FLAG(uint64_t, seed, 20261214, "seed of the kill moments and the returns");
ABSL_FLAG(std::string, dir, "", "scratch folder (default: a fresh one under /tmp)");
ABSL_FLAG(int, max_wait_ms, 300, "longest wait before a kill");
ABSL_FLAG(uint32_t, big_entries, 0,
          "entries of table \"a\" (default 2048): 16777216 for the 16M-entry campaign, whose "
          "updates are all log records (kept to a few rounds: every check loads the table)");
ABSL_FLAG(uint64_t, min_log_records, 256,
          "ccbetad's --min_log_records: small, so that the entry log is folded and its rows "
          "deleted many times a round (kills land in those commits too)");

namespace ccbeta {
namespace {

namespace fs = std::filesystem;

constexpr int kProducers = 4;  // the last one in lockstep
constexpr int kBatchSize = 32;

struct TableSpec {
  const char* name;
  uint32_t entries;
  int rule;  // 0 ccbeta, 1 fixed 0.2, 2 reducing
};
// Table "a" takes --big_entries entries when set (before anything runs).
TableSpec kTables[] = {{"a", 2048, 0}, {"b", 1000, 1}, {"c", 300, 2}};

struct Batch {
  std::string table;
  std::vector<uint64_t> keys;
  std::vector<double> values;
};

// Producer p's batch j (1-based): the same every time it is asked for.
Batch MakeBatch(uint64_t seed, int p, uint64_t j) {
  std::mt19937_64 rng(seed ^ (static_cast<uint64_t>(p) * 0x9e3779b97f4a7c15ull + j));
  const TableSpec& t = kTables[j % 3];
  Batch b;
  b.table = t.name;
  for (int i = 0; i < kBatchSize; ++i) {
    uint64_t key = rng() % t.entries;
    key = key - key % kProducers + static_cast<uint64_t>(p);
    if (key >= t.entries) key -= kProducers;
    b.keys.push_back(key);
    // A step every 500 batches plus uniform noise: beta moves over its range.
    b.values.push_back(static_cast<double>((j / 500) % 2) +
                       static_cast<double>(rng() >> 11) * 0x1.0p-53 - 0.5);
  }
  return b;
}

std::string Producer(int p) { return absl::StrCat("campaign-", p); }

TableConfig Config(const TableSpec& t) {
  TableConfig c;
  c.name = t.name;
  c.shape = {t.entries};
  if (t.rule == 1) c.rule = *FixedRule::Create(0.2);
  if (t.rule == 2) c.rule = *ReducingRule::Create();
  return c;
}

v1::Table Spec(const TableSpec& t) {
  v1::Table s = testing::Spec(t.name, {t.entries});
  if (t.rule == 1) s.mutable_rule()->mutable_fixed()->set_beta(0.2);
  if (t.rule == 2) s.mutable_rule()->mutable_reducing();
  return s;
}

struct Totals {
  int rounds = 0;
  uint64_t batches_sent = 0, acknowledged = 0, persisted = 0;
  uint64_t lost = 0, duplicated = 0, different = 0, went_back = 0;
  int integrity_failures = 0;
  bool failed = false;
  // The entry log as the kills left it: its largest size, and whether rows
  // had been deleted and chunks folded (the campaign must reach both).
  int64_t most_log_records = 0, first_log_id = 0, folded_chunks = 0;
};

// The in-process replay, advanced to each check's persisted seqs.
class Replay {
 public:
  explicit Replay(uint64_t seed) : seed_(seed), registry_(EstimatorRegistry::Limits{}) {
    for (const TableSpec& t : kTables) (void)registry_.CreateTable(Config(t));
  }
  void AdvanceTo(int p, uint64_t seq) {
    for (uint64_t j = applied_[p] + 1; j <= seq; ++j) {
      const Batch b = MakeBatch(seed_, p, j);
      (void)registry_.ApplyBatch(Producer(p), j, b.table, b.keys, b.values, {});
    }
    if (seq > applied_[p]) applied_[p] = seq;
  }
  uint64_t applied(int p) const { return applied_[p]; }
  EstimatorRegistry& registry() { return registry_; }

 private:
  const uint64_t seed_;
  EstimatorRegistry registry_;
  uint64_t applied_[kProducers] = {};
};

// Checks the database a dead (or stopped) ccbetad left at `path` against
// what producers were told and the replay. Returns false on any failure.
bool CheckDatabase(const std::string& path, const uint64_t told[kProducers], Replay& replay,
                   Totals& totals, const char* when) {
  bool ok = true;
  {
    store::Database::Options o;
    o.create = false;
    absl::StatusOr<std::unique_ptr<store::Database>> db = store::Database::Open(path, o);
    absl::StatusOr<std::string> integrity =
        db.ok() ? (*db)->QueryText("PRAGMA integrity_check") : db.status();
    if (!integrity.ok() || *integrity != "ok") {
      std::fprintf(stderr, "%s: integrity_check: %s\n", when,
                   integrity.ok() ? integrity->c_str() : integrity.status().ToString().c_str());
      ++totals.integrity_failures;
      ok = false;
    }
  }
  {
    store::Database::Options o;
    o.create = false;
    absl::StatusOr<std::unique_ptr<store::Database>> db = store::Database::Open(path, o);
    if (db.ok()) {
      totals.most_log_records = std::max(
          totals.most_log_records,
          (*db)->QueryInt("SELECT coalesce(sum(length(data)), 0) / 72 FROM log").value_or(0));
      totals.first_log_id = std::max(
          totals.first_log_id, (*db)->QueryInt("SELECT coalesce(min(id), 0) FROM log").value_or(0));
      totals.folded_chunks = std::max(
          totals.folded_chunks,
          (*db)->QueryInt("SELECT count(*) FROM chunks WHERE log_from > 0").value_or(0));
    }
  }
  store::EstimatorStore::Options options;
  options.path = path;
  absl::StatusOr<std::unique_ptr<store::EstimatorStore>> store =
      store::EstimatorStore::Open(options);
  EstimatorRegistry loaded(EstimatorRegistry::Limits{});
  absl::Status load = store.ok() ? (*store)->LoadInto(loaded) : store.status();
  if (!load.ok()) {
    std::fprintf(stderr, "%s: cannot load the database: %s\n", when, load.ToString().c_str());
    return false;
  }
  for (int p = 0; p < kProducers; ++p) {
    const uint64_t persisted = loaded.LastApplied(Producer(p));
    if (persisted < told[p]) {
      std::fprintf(stderr, "%s: %s was told seq %" PRIu64 " is durable, the file has %" PRIu64 "\n",
                   when, Producer(p).c_str(), told[p], persisted);
      totals.lost += told[p] - persisted;
      ok = false;
    }
    if (persisted < replay.applied(p)) {
      std::fprintf(stderr, "%s: %s went back from seq %" PRIu64 " to %" PRIu64 "\n", when,
                   Producer(p).c_str(), replay.applied(p), persisted);
      ++totals.went_back;
      ok = false;
    }
    replay.AdvanceTo(p, persisted);
  }
  for (const TableSpec& t : kTables) {
    absl::StatusOr<std::vector<EntryState>> got = loaded.Read(t.name, 0, t.entries);
    absl::StatusOr<std::vector<EntryState>> want = replay.registry().Read(t.name, 0, t.entries);
    if (!got.ok() || !want.ok() || got->size() != want->size()) {
      std::fprintf(stderr, "%s: table %s is missing or has the wrong size\n", when, t.name);
      ok = false;
      continue;
    }
    for (size_t k = 0; k < got->size(); ++k) {
      const EntryState& g = (*got)[k];
      const EntryState& w = (*want)[k];
      if (std::memcmp(&g, &w, sizeof g) == 0) continue;
      ++totals.different;
      if (g.count > w.count) totals.duplicated += g.count - w.count;
      if (totals.different <= 5) {
        std::fprintf(stderr,
                     "%s: table %s key %zu: file count %" PRIu64
                     " estimate %.17g, replay "
                     "count %" PRIu64 " estimate %.17g\n",
                     when, t.name, k, g.count, g.estimate, w.count, w.estimate);
      }
      ok = false;
    }
  }
  return ok;
}

int Run() {
  const std::string ccbetad = absl::GetFlag(FLAGS_ccbetad);
  if (absl::GetFlag(FLAGS_big_entries) > 0) kTables[0].entries = absl::GetFlag(FLAGS_big_entries);
  const uint64_t seed = absl::GetFlag(FLAGS_seed);
  if (ccbetad.empty()) {
    std::fprintf(stderr, "ccbeta-crash-campaign: --ccbetad is required\n");
    return 2;
  }
  fs::path dir = absl::GetFlag(FLAGS_dir);
  if (dir.empty()) dir = fs::temp_directory_path() / absl::StrCat("ccbeta-crash-", getpid());
  fs::remove_all(dir);
  fs::create_directories(dir);
  const std::string target = "unix:" + (dir / "sock").string();
  const std::string db = (dir / "ccbeta.db").string();
  auto daemon = [&] {
    auto d = std::make_unique<testing::DaemonProcess>(
        ccbetad,
        std::vector<std::string>{
            "--listen=" + target, "--db=" + db, "--commit_interval=2ms",
            absl::StrCat("--min_log_records=", absl::GetFlag(FLAGS_min_log_records))});
    d->set_output((dir / "ccbetad.log").string());
    return d;
  };
  auto server = daemon();
  if (!server->Start() || !server->WaitServing(target, absl::Seconds(30))) {
    std::fprintf(stderr, "ccbetad did not start\n");
    return 1;
  }
  {
    auto client = Client::Connect(target);
    for (const TableSpec& t : kTables) {
      if (absl::StatusOr<v1::Table> created = client->CreateTable(Spec(t)); !created.ok()) {
        std::fprintf(stderr, "CreateTable %s: %s\n", t.name, created.status().ToString().c_str());
        return 1;
      }
    }
  }

  std::atomic<bool> stop{false};
  std::atomic<uint64_t> told[kProducers] = {};
  std::atomic<uint64_t> sent[kProducers] = {};
  std::atomic<int> errors{0};
  // The streaming producers' streams, for the durable_seq each knows at a
  // kill (thread-safe); alive until the producers stop.
  std::atomic<UpdateStream*> streams[kProducers] = {};
  std::vector<std::thread> producers;
  for (int p = 0; p < kProducers; ++p) {
    producers.emplace_back([&, p] {
      auto own = Client::Connect(target);  // its own channel, as a separate learner
      uint64_t j = 0;
      if (p == kProducers - 1) {
        LockstepStream::Options o;
        o.producer_id = Producer(p);
        o.initial_backoff = absl::Milliseconds(5);
        o.max_backoff = absl::Milliseconds(100);
        auto stream = LockstepStream::Open(own.get(), o);
        if (!stream.ok()) {
          ++errors;
          return;
        }
        while (!stop.load()) {
          const Batch b = MakeBatch(seed, p, ++j);
          absl::StatusOr<UpdateStream::Result> r = (*stream)->Apply(b.table, b.keys, b.values);
          if (!r.ok() || !r->status.ok()) ++errors;
          sent[p] = j;
          told[p] = (*stream)->durable_seq();
          absl::SleepFor(absl::Milliseconds(2));
        }
        if (!(*stream)->Sync().ok()) ++errors;
        told[p] = (*stream)->durable_seq();
        return;
      }
      UpdateStream::Options o;
      o.producer_id = Producer(p);
      o.max_retained_batches = 64;
      o.initial_backoff = absl::Milliseconds(5);
      o.max_backoff = absl::Milliseconds(100);
      auto stream = UpdateStream::Open(own->stub(), o, [&](const UpdateStream::Result& r) {
        if (!r.status.ok()) ++errors;
      });
      if (!stream.ok()) {
        ++errors;
        return;
      }
      streams[p] = stream->get();
      while (!stop.load()) {
        const Batch b = MakeBatch(seed, p, ++j);
        if (!(*stream)->AddBatch(b.table, b.keys, b.values).ok()) ++errors;
        sent[p] = j;
        told[p] = (*stream)->durable_seq();
        absl::SleepFor(absl::Milliseconds(1));
      }
      if (!(*stream)->Drain(absl::Seconds(120), /*durable=*/true).ok()) ++errors;
      told[p] = (*stream)->durable_seq();
      streams[p] = nullptr;
    });
  }

  Totals totals;
  Replay replay(seed);
  std::mt19937_64 rng(seed);
  const int rounds = absl::GetFlag(FLAGS_rounds);
  for (int round = 1; round <= rounds; ++round) {
    absl::SleepFor(absl::Milliseconds(
        std::uniform_int_distribution<int>(20, absl::GetFlag(FLAGS_max_wait_ms))(rng)));
    server->Kill();
    // What each producer had been told when the server died.
    uint64_t told_now[kProducers];
    for (int p = 0; p < kProducers; ++p) {
      UpdateStream* stream = streams[p].load();
      told_now[p] = stream != nullptr ? stream->durable_seq() : told[p].load();
    }
    const std::string when = absl::StrCat("round ", round);
    if (!CheckDatabase(db, told_now, replay, totals, when.c_str())) totals.failed = true;
    ++totals.rounds;
    server = daemon();
    if (!server->Start() || !server->WaitServing(target, absl::Seconds(30))) {
      std::fprintf(stderr, "%s: ccbetad did not restart\n", when.c_str());
      totals.failed = true;
      break;
    }
  }

  stop = true;
  for (std::thread& t : producers) t.join();
  const int stopped = server->Stop();
  uint64_t all[kProducers];
  for (int p = 0; p < kProducers; ++p) {
    all[p] = sent[p].load();
    totals.batches_sent += all[p];
    totals.acknowledged += told[p].load();
    if (told[p].load() != all[p]) {
      std::fprintf(stderr, "final: %s sent %" PRIu64 " batches, %" PRIu64 " reported durable\n",
                   Producer(p).c_str(), all[p], told[p].load());
      totals.failed = true;
    }
  }
  if (!CheckDatabase(db, all, replay, totals, "final")) totals.failed = true;
  for (int p = 0; p < kProducers; ++p) totals.persisted += replay.applied(p);
  std::printf("entry log: at most %" PRId64 " records; its oldest row reached id %" PRId64
              " (older rows deleted); %" PRId64 " chunk rows written whole under the log\n",
              totals.most_log_records, totals.first_log_id, totals.folded_chunks);
  // A 16M-entry table's sweep takes 8M records: a few rounds fold slices of
  // it but never get round to deleting rows.
  const bool big = absl::GetFlag(FLAGS_big_entries) > 0;
  if (totals.folded_chunks == 0 || (!big && totals.first_log_id <= 1)) {
    std::fprintf(stderr, "final: the log was never folded and trimmed: this run tested neither\n");
    totals.failed = true;
  }
  if (stopped != 0 || errors.load() != 0) {
    std::fprintf(stderr, "final: ccbetad exit %d, %d producer errors\n", stopped, errors.load());
    totals.failed = true;
  }
  std::printf("crash campaign: %d rounds (SIGKILL each), %d producers, %zu tables, %" PRIu64
              " batches = %" PRIu64 " updates sent, %" PRIu64 " acknowledged durable, %" PRIu64
              " persisted, lost = %" PRIu64 ", duplicated = %" PRIu64
              ", entries different from the replay = %" PRIu64 ", integrity failures = %d: %s\n",
              totals.rounds, kProducers, std::size(kTables), totals.batches_sent,
              totals.batches_sent * kBatchSize, totals.acknowledged, totals.persisted, totals.lost,
              totals.duplicated, totals.different, totals.integrity_failures,
              totals.failed ? "FAILED" : "ok");
  if (!totals.failed) fs::remove_all(dir);
  return totals.failed ? 1 : 0;
}

}  // namespace
}  // namespace ccbeta

int main(int argc, char** argv) {
  absl::ParseCommandLine(argc, argv);
  return ccbeta::Run();
}
