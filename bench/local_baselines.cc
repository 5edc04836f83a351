#include "bench/local_baselines.h"

#include <cstdint>
#include <memory>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "core/entry_state.h"
#include "core/estimator_table.h"
#include "core/step_size_rule.h"
#include "server/store/sqlite.h"

namespace ccbeta::bench {

double InProcess(const Workload& w, int batch, double seconds) {
  EstimatorTable table = *EstimatorTable::Create(w.entries, *CcBetaRule::Create({}), 0.0);
  // Drawn ahead, as a server has its batch decoded before it applies it:
  // 2^20 pairs, far more distinct keys than the caches hold.
  KeyGen gen(w, 3);
  std::vector<uint64_t> keys(size_t{1} << 20);
  std::vector<double> values(keys.size());
  for (size_t i = 0; i < keys.size(); ++i) {
    keys[i] = gen.Next();
    values[i] = gen.Value();
  }
  uint64_t done = 0;
  size_t cursor = 0;
  const Clock::time_point t0 = Clock::now();
  const Clock::time_point end = After(t0, seconds);
  while (Clock::now() < end) {
    for (int rep = 0; rep < 64; ++rep) {
      if (cursor + static_cast<size_t>(batch) > keys.size()) cursor = 0;
      const absl::Status s =
          table.Apply(absl::MakeConstSpan(keys).subspan(cursor, static_cast<size_t>(batch)),
                      absl::MakeConstSpan(values).subspan(cursor, static_cast<size_t>(batch)));
      if (!s.ok()) return 0;
      cursor += static_cast<size_t>(batch);
      done += static_cast<uint64_t>(batch);
    }
  }
  return static_cast<double>(done) / SecondsSince(t0);
}

double Sqlite(const Workload& w, int batch, double seconds, const std::string& path) {
  absl::StatusOr<std::unique_ptr<store::Database>> db = store::Database::Open(path, {});
  if (!db.ok()) return 0;
  store::Database& d = **db;
  if (!d.Exec("PRAGMA journal_mode=WAL; PRAGMA synchronous=FULL;CREATE TABLE IF NOT EXISTS q(key "
              "INTEGER PRIMARY KEY, estimate REAL, beta REAL, cc REAL, count INTEGER, s0 REAL, s1 "
              "REAL, s2 REAL)")
           .ok()) {
    return 0;
  }
  absl::StatusOr<store::Statement> read =
      d.Prepare("SELECT estimate, beta, cc, count, s0, s1, s2 FROM q WHERE key = ?");
  absl::StatusOr<store::Statement> write = d.Prepare(
      "INSERT INTO q VALUES (?, ?, ?, ?, ?, ?, ?, ?) ON CONFLICT(key) DO UPDATE SET estimate = "
      "excluded.estimate, beta = excluded.beta, cc = excluded.cc, count = excluded.count, s0 = "
      "excluded.s0, s1 = excluded.s1, s2 = excluded.s2");
  if (!read.ok() || !write.ok()) return 0;
  const CcBetaRule rule = *CcBetaRule::Create({});
  KeyGen keys(w, 3);
  uint64_t done = 0;
  const Clock::time_point t0 = Clock::now();
  const Clock::time_point end = After(t0, seconds);
  while (Clock::now() < end) {
    absl::StatusOr<store::Transaction> tx = store::Transaction::Begin(d);
    if (!tx.ok()) return 0;
    for (int i = 0; i < batch; ++i) {
      const int64_t key = static_cast<int64_t>(keys.Next());
      EntryState e;
      read->Reset();
      if (!read->BindInt(0, key).ok()) return 0;
      absl::StatusOr<bool> row = read->Step();
      if (!row.ok()) return 0;
      if (*row) {
        e.estimate = read->ColumnDouble(0);
        e.beta = read->ColumnDouble(1);
        e.cc = read->ColumnDouble(2);
        e.count = static_cast<uint64_t>(read->ColumnInt(3));
        for (int j = 0; j < 3; ++j) e.rule_state[j] = read->ColumnDouble(4 + j);
      }
      const double error = keys.Value() - e.estimate;
      e.beta = rule.NextBeta(e, error);
      e.estimate += e.beta * error;
      ++e.count;
      write->Reset();
      if (!write->BindInt(0, key).ok() || !write->BindDouble(1, e.estimate).ok() ||
          !write->BindDouble(2, e.beta).ok() || !write->BindDouble(3, e.cc).ok() ||
          !write->BindInt(4, static_cast<int64_t>(e.count)).ok() ||
          !write->BindDouble(5, e.rule_state[0]).ok() ||
          !write->BindDouble(6, e.rule_state[1]).ok() ||
          !write->BindDouble(7, e.rule_state[2]).ok() || !write->Run().ok()) {
        return 0;
      }
    }
    if (!tx->Commit().ok()) return 0;
    done += static_cast<uint64_t>(batch);
  }
  return static_cast<double>(done) / SecondsSince(t0);
}

}  // namespace ccbeta::bench
