#include "core/estimator_table.h"

#include <cmath>
#include <cstring>
#include <limits>
#include <vector>

#include "gtest/gtest.h"

namespace ccbeta {
namespace {

// Bit-for-bit copy of every entry, to check that a rejected batch changed
// nothing at all (not merely nothing visible through one field).
std::vector<unsigned char> Snapshot(const EstimatorTable& table) {
  std::vector<unsigned char> bytes(table.size() * sizeof(EntryState));
  std::memcpy(bytes.data(), table.entries().data(), bytes.size());
  return bytes;
}

EstimatorTable MakeTable(uint64_t entries, double initial = 0.0) {
  absl::StatusOr<CcBetaRule> rule = CcBetaRule::Create({});
  EXPECT_TRUE(rule.ok());
  absl::StatusOr<EstimatorTable> table = EstimatorTable::Create(entries, *rule, initial);
  EXPECT_TRUE(table.ok()) << table.status();
  return std::move(*table);
}

// A table with some history, so "unchanged" is not trivially all zeros.
EstimatorTable WarmTable() {
  EstimatorTable table = MakeTable(8, 0.25);
  std::vector<uint64_t> keys = {0, 1, 2, 3, 0, 1, 5, 0};
  std::vector<double> values = {1.0, -2.0, 0.5, 0.25, 0.75, -1.0, 3.0, 0.9};
  EXPECT_TRUE(table.Apply(keys, values).ok());
  return table;
}

TEST(EstimatorTableTest, CreateStartsEveryEntryAtTheInitialEstimate) {
  EstimatorTable table = MakeTable(16, 2.5);
  EXPECT_EQ(table.size(), 16u);
  EXPECT_EQ(table.total_updates(), 0u);
  for (const EntryState& e : table.entries()) {
    EXPECT_EQ(e.estimate, 2.5);
    EXPECT_EQ(e.count, 0u);
    EXPECT_EQ(e.beta, 0.0);
    EXPECT_EQ(e.variance, 0.0);
  }
}

TEST(EstimatorTableTest, CreateRejectsBadArguments) {
  const StepSizeRule rule = *FixedRule::Create(0.1);
  absl::StatusOr<EstimatorTable> empty = EstimatorTable::Create(0, rule, 0.0);
  EXPECT_EQ(empty.status().code(), absl::StatusCode::kInvalidArgument);
  absl::StatusOr<EstimatorTable> nan =
      EstimatorTable::Create(4, rule, std::numeric_limits<double>::quiet_NaN());
  EXPECT_EQ(nan.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(nan.status().message().find("initial_estimate"), absl::string_view::npos);
  absl::StatusOr<EstimatorTable> huge = EstimatorTable::Create(uint64_t{1} << 60, rule, 0.0);
  EXPECT_EQ(huge.status().code(), absl::StatusCode::kResourceExhausted);
}

TEST(EstimatorTableTest, ApplyFillsOutputsAndCounts) {
  EstimatorTable table = MakeTable(4);
  std::vector<uint64_t> keys = {2, 3};
  std::vector<double> values = {0.5, -1.5};
  std::vector<double> estimates(2), betas(2), ccs(2);
  std::vector<uint64_t> counts(2);
  ASSERT_TRUE(table.Apply(keys, values, {absl::MakeSpan(estimates), absl::MakeSpan(betas),
                                         absl::MakeSpan(ccs), absl::MakeSpan(counts)})
                  .ok());
  EXPECT_EQ(estimates, (std::vector<double>{0.5, -1.5}));
  EXPECT_EQ(betas, (std::vector<double>{1.0, 1.0}));
  EXPECT_EQ(ccs, (std::vector<double>{1.0, 1.0}));
  EXPECT_EQ(counts, (std::vector<uint64_t>{1, 1}));
  EXPECT_EQ(table.entry(0).count, 0u);
  EXPECT_EQ(table.total_updates(), 2u);
}

TEST(EstimatorTableTest, RepeatedKeyInOneBatchAppliesInOrder) {
  EstimatorTable one_batch = MakeTable(2);
  EstimatorTable separate = MakeTable(2);
  std::vector<uint64_t> keys = {1, 1, 0, 1};
  std::vector<double> values = {0.5, 0.7, 3.0, 0.0};
  ASSERT_TRUE(one_batch.Apply(keys, values).ok());
  for (size_t i = 0; i < keys.size(); ++i) {
    ASSERT_TRUE(separate.Apply({&keys[i], 1}, {&values[i], 1}).ok());
  }
  EXPECT_EQ(Snapshot(one_batch), Snapshot(separate));
  EXPECT_EQ(one_batch.entry(1).count, 3u);
}

TEST(EstimatorTableTest, NonFiniteValueRejectsWholeBatchNamingIndex) {
  for (double bad : {std::numeric_limits<double>::quiet_NaN(),
                     std::numeric_limits<double>::infinity(),
                     -std::numeric_limits<double>::infinity()}) {
    EstimatorTable table = WarmTable();
    const std::vector<unsigned char> before = Snapshot(table);
    const uint64_t total = table.total_updates();
    std::vector<uint64_t> keys = {0, 1, 2, 3};
    std::vector<double> values = {1.0, 2.0, bad, 4.0};
    absl::Status status = table.Apply(keys, values);
    EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument) << bad;
    EXPECT_NE(status.message().find("index 2"), absl::string_view::npos) << status;
    EXPECT_EQ(Snapshot(table), before);
    EXPECT_EQ(table.total_updates(), total);
  }
}

// Regression, found by the bad-input table: -1e308 then 1e308 made D
// overflow to infinity, the entry's estimate became inf and its variance NaN,
// and the database that held them could not be loaded again.
TEST(EstimatorTableTest, HugeFiniteValuesThatWouldOverflowTheStateAreRejected) {
  EstimatorTable table = WarmTable();
  const std::vector<unsigned char> before = Snapshot(table);
  for (double v : {1e308, -std::numeric_limits<double>::max(), std::nextafter(1e100, 1e101)}) {
    const std::vector<uint64_t> keys = {4};
    const std::vector<double> values = {v};
    absl::Status s = table.Apply(keys, values);
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << v;
    EXPECT_NE(s.message().find("at most 1e100"), std::string::npos) << s;
  }
  EXPECT_EQ(Snapshot(table), before);
  EXPECT_EQ(EstimatorTable::Create(4, *FixedRule::Create(0.5), 1e101).status().code(),
            absl::StatusCode::kInvalidArgument);
}

// At the bound, with the rule most prone to overflow (raw errors, sums that
// never decay), alternating extremes keep every number of the state finite.
TEST(EstimatorTableTest, ValuesAtTheBoundKeepEveryNumberFinite) {
  CcBetaRule::Params p;
  p.k = 1.0;
  p.normalisation = CcBetaRule::Normalisation::kRaw;
  absl::StatusOr<EstimatorTable> table = EstimatorTable::Create(1, *CcBetaRule::Create(p), -1e100);
  ASSERT_TRUE(table.ok());
  std::vector<uint64_t> keys(10000, 0);
  std::vector<double> values(keys.size());
  for (size_t i = 0; i < values.size(); ++i) values[i] = i % 2 == 0 ? 1e100 : -1e100;
  ASSERT_TRUE(table->Apply(keys, values).ok());
  const EntryState& e = table->entry(0);
  for (double v : {e.estimate, e.beta, e.cc, e.variance, e.rule_state[0], e.rule_state[1],
                   e.rule_state[2]}) {
    EXPECT_TRUE(std::isfinite(v)) << v;
  }
  EXPECT_EQ(e.count, 10000u);
}

TEST(EstimatorTableTest, KeyOutOfRangeRejectsWholeBatch) {
  EstimatorTable table = WarmTable();
  const std::vector<unsigned char> before = Snapshot(table);
  std::vector<uint64_t> keys = {0, 7, 8, 1};
  std::vector<double> values = {1.0, 2.0, 3.0, 4.0};
  absl::Status status = table.Apply(keys, values);
  EXPECT_EQ(status.code(), absl::StatusCode::kOutOfRange);
  EXPECT_NE(status.message().find("key 8 at index 2"), absl::string_view::npos) << status;
  EXPECT_EQ(Snapshot(table), before);
}

TEST(EstimatorTableTest, MismatchedLengthsRejected) {
  EstimatorTable table = WarmTable();
  const std::vector<unsigned char> before = Snapshot(table);
  std::vector<uint64_t> keys = {0, 1};
  std::vector<double> values = {1.0};
  EXPECT_EQ(table.Apply(keys, values).code(), absl::StatusCode::kInvalidArgument);
  std::vector<double> two = {1.0, 2.0};
  std::vector<double> short_out(1);
  std::vector<uint64_t> counts(2);
  EXPECT_EQ(table
                .Apply(keys, two,
                       {absl::MakeSpan(short_out), absl::MakeSpan(short_out),
                        absl::MakeSpan(short_out), absl::MakeSpan(counts)})
                .code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(Snapshot(table), before);
}

TEST(EstimatorTableTest, EmptyBatchIsANoOp) {
  EstimatorTable table = WarmTable();
  const std::vector<unsigned char> before = Snapshot(table);
  EXPECT_TRUE(table.Apply({}, {}).ok());
  EXPECT_EQ(Snapshot(table), before);
}

TEST(EstimatorTableTest, ResetRestoresInitialState) {
  EstimatorTable table = WarmTable();
  table.Reset();
  EXPECT_EQ(Snapshot(table), Snapshot(MakeTable(8, 0.25)));
  EXPECT_EQ(table.total_updates(), 0u);
}

TEST(EstimatorTableTest, RestoreOverwritesOneEntryAndContinuesIdentically) {
  // Restoring a warm table's entries into a fresh one and continuing must
  // match continuing the original: this is what loading from disk relies on.
  EstimatorTable warm = WarmTable();
  EstimatorTable restored = MakeTable(8, 0.25);
  for (uint64_t k = 0; k < warm.size(); ++k) {
    ASSERT_TRUE(restored.Restore(k, warm.entry(k)).ok());
  }
  restored.set_total_updates(warm.total_updates());
  std::vector<uint64_t> keys = {0, 5, 7};
  std::vector<double> values = {0.1, 0.2, 0.3};
  ASSERT_TRUE(warm.Apply(keys, values).ok());
  ASSERT_TRUE(restored.Apply(keys, values).ok());
  EXPECT_EQ(Snapshot(restored), Snapshot(warm));
  EXPECT_EQ(restored.total_updates(), warm.total_updates());

  EXPECT_EQ(restored.Restore(8, warm.entry(0)).code(), absl::StatusCode::kOutOfRange);
  EntryState bad = warm.entry(0);
  bad.estimate = std::numeric_limits<double>::infinity();
  EXPECT_EQ(restored.Restore(0, bad).code(), absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace ccbeta
