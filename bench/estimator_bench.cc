// Batch-update throughput of the estimator core (`EstimatorTable::Apply`):
// updates per second for fixed, reducing and ccBeta on a 4,096-entry table
// (fits in L2) and a 16M-entry table (1 GiB, far beyond any cache), with
// keys sequential or uniformly random. Each iteration applies one batch of
// `kBatch` updates with outputs written, as the service does.
//
// BM_SoaLayout runs the same ccBeta arithmetic over a structure-of-arrays
// layout (one array per field), to measure the layout choice documented in
// docs/PERFORMANCE.md.
//
//   build/bench/ccbeta-estimator-bench --benchmark_counters_tabular=true

#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

#include "benchmark/benchmark.h"
#include "core/estimator_table.h"

namespace ccbeta {
namespace {

constexpr size_t kBatch = 1024;
constexpr size_t kKeyCycle = 1 << 20;  // precomputed keys, reused cyclically

enum RuleKind { kFixed, kReducing, kCcBeta };
enum Pattern { kSequential, kRandom };

StepSizeRule MakeRule(int kind) {
  switch (kind) {
    case kFixed:
      return *FixedRule::Create(0.1);
    case kReducing:
      return *ReducingRule::Create();
    default:
      return *CcBetaRule::Create({});
  }
}

std::vector<uint64_t> MakeKeys(uint64_t entries, int pattern) {
  std::vector<uint64_t> keys(kKeyCycle);
  std::mt19937_64 rng(1);
  for (size_t i = 0; i < kKeyCycle; ++i) {
    keys[i] = pattern == kSequential ? i % entries : rng() % entries;
  }
  return keys;
}

std::vector<double> MakeValues() {
  std::vector<double> values(kKeyCycle);
  std::mt19937_64 rng(2);
  std::uniform_real_distribution<double> noise(-0.25, 0.25);
  for (double& v : values) v = noise(rng);
  return values;
}

void BM_BatchUpdate(benchmark::State& state) {
  const int kind = static_cast<int>(state.range(0));
  const uint64_t entries = static_cast<uint64_t>(state.range(1));
  const int pattern = static_cast<int>(state.range(2));
  EstimatorTable table = *EstimatorTable::Create(entries, MakeRule(kind), 0.0);
  const std::vector<uint64_t> keys = MakeKeys(entries, pattern);
  const std::vector<double> values = MakeValues();
  std::vector<double> estimates(kBatch), betas(kBatch), ccs(kBatch);
  std::vector<uint64_t> counts(kBatch);
  const UpdateOutputs out{absl::MakeSpan(estimates), absl::MakeSpan(betas),
                          absl::MakeSpan(ccs), absl::MakeSpan(counts)};
  size_t offset = 0;
  for (auto _ : state) {
    const absl::Status status =
        table.Apply(absl::MakeConstSpan(keys).subspan(offset, kBatch),
                    absl::MakeConstSpan(values).subspan(offset, kBatch), out);
    benchmark::DoNotOptimize(status);
    benchmark::DoNotOptimize(estimates.data());
    offset = (offset + kBatch) % kKeyCycle;
  }
  state.SetItemsProcessed(static_cast<int64_t>(state.iterations() * kBatch));
  static const char* kRules[] = {"fixed", "reducing", "ccbeta"};
  state.SetLabel(std::string(kRules[kind]) + (pattern == kSequential ? "/seq" : "/random"));
}

void BatchArgs(benchmark::internal::Benchmark* b) {
  for (int64_t entries : {int64_t{4096}, int64_t{16} << 20}) {
    for (int pattern : {kSequential, kRandom}) {
      for (int kind : {kFixed, kReducing, kCcBeta}) b->Args({kind, entries, pattern});
    }
  }
  b->ArgNames({"rule", "entries", "random"});
}
BENCHMARK(BM_BatchUpdate)->Apply(BatchArgs)->UseRealTime();

// Every rule's own cost: the batch kernel on a table that fits in L1 (256
// entries, sequential keys), so the time is the rule's arithmetic, not
// memory. Index 0-2: ccbeta, fixed-0.1, reducing; then each parameter rule
// at its defaults.
std::vector<std::pair<std::string, StepSizeRule>> EveryRule() {
  std::vector<std::pair<std::string, StepSizeRule>> rules = {
      {"ccbeta", *CcBetaRule::Create({})},
      {"fixed", *FixedRule::Create(0.1)},
      {"reducing", *ReducingRule::Create()}};
  for (const ParamRuleKind& kind : ParamRuleKinds()) {
    rules.emplace_back(std::string(kind.name), *MakeParamRule(kind.name, {}));
  }
  return rules;
}

void BM_EveryRule(benchmark::State& state) {
  const auto rule = EveryRule()[static_cast<size_t>(state.range(0))];
  EstimatorTable table = *EstimatorTable::Create(256, rule.second, 0.0);
  const std::vector<uint64_t> keys = MakeKeys(256, kSequential);
  const std::vector<double> values = MakeValues();
  size_t offset = 0;
  for (auto _ : state) {
    const absl::Status status = table.Apply(absl::MakeConstSpan(keys).subspan(offset, kBatch),
                                            absl::MakeConstSpan(values).subspan(offset, kBatch));
    benchmark::DoNotOptimize(status);
    offset = (offset + kBatch) % kKeyCycle;
  }
  state.SetItemsProcessed(static_cast<int64_t>(state.iterations() * kBatch));
  state.SetLabel(rule.first);
}
BENCHMARK(BM_EveryRule)->DenseRange(0, 14)->ArgName("rule")->UseRealTime();

// The alternative layout: each field of `EntryState` in its own array. The
// update gathers an entry into a local `EntryState`, runs the same rule code,
// and scatters it back, so the arithmetic is identical and only the memory
// traffic differs. It validates and writes all four outputs, as `Apply` does.
struct SoaTable {
  explicit SoaTable(size_t n)
      : estimate(n), beta(n), cc(n), variance(n), count(n), s0(n), s1(n), s2(n) {}
  std::vector<double> estimate, beta, cc, variance;
  std::vector<uint64_t> count;
  std::vector<double> s0, s1, s2;
};

void BM_SoaLayout(benchmark::State& state) {
  const uint64_t entries = static_cast<uint64_t>(state.range(0));
  const int pattern = static_cast<int>(state.range(1));
  const CcBetaRule rule = *CcBetaRule::Create({});
  SoaTable t(entries);
  const std::vector<uint64_t> keys = MakeKeys(entries, pattern);
  const std::vector<double> values = MakeValues();
  std::vector<double> estimates(kBatch), betas(kBatch), ccs(kBatch);
  std::vector<uint64_t> counts(kBatch);
  size_t offset = 0;
  for (auto _ : state) {
    // The same validation pass `EstimatorTable::Apply` makes.
    uint64_t max_key = 0;
    bool bad = false;
    for (size_t i = 0; i < kBatch; ++i) {
      max_key = std::max(max_key, keys[offset + i]);
      bad |= !std::isfinite(values[offset + i]);
    }
    if (max_key >= entries || bad) state.SkipWithError("bad batch");
    for (size_t i = 0; i < kBatch; ++i) {
      const uint64_t k = keys[offset + i];
      EntryState e;
      e.estimate = t.estimate[k];
      e.variance = t.variance[k];
      e.count = t.count[k];
      e.rule_state[0] = t.s0[k];
      e.rule_state[1] = t.s1[k];
      e.rule_state[2] = t.s2[k];
      const double error = values[offset + i] - e.estimate;
      const double beta = rule.NextBeta(e, error);
      t.estimate[k] = e.estimate + beta * error;
      t.variance[k] = (1.0 - beta) * (e.variance + beta * error * error);
      t.beta[k] = beta;
      t.cc[k] = e.cc;
      t.count[k] = e.count + 1;
      t.s0[k] = e.rule_state[0];
      t.s1[k] = e.rule_state[1];
      t.s2[k] = e.rule_state[2];
      estimates[i] = t.estimate[k];
      betas[i] = beta;
      ccs[i] = e.cc;
      counts[i] = e.count + 1;
    }
    benchmark::DoNotOptimize(estimates.data());
    offset = (offset + kBatch) % kKeyCycle;
  }
  state.SetItemsProcessed(static_cast<int64_t>(state.iterations() * kBatch));
  state.SetLabel(std::string("ccbeta-soa") + (pattern == kSequential ? "/seq" : "/random"));
}
BENCHMARK(BM_SoaLayout)
    ->ArgsProduct({{4096, int64_t{16} << 20}, {kSequential, kRandom}})
    ->ArgNames({"entries", "random"})
    ->UseRealTime();

}  // namespace
}  // namespace ccbeta

BENCHMARK_MAIN();
