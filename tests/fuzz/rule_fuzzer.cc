// libFuzzer target: every step-size rule, with any parameters it accepts,
// fed any returns from any state it accepts (issue 17: legal parameters
// such as kesten a=1e-300, a tiny STC tau, a huge Autostep mu or OSA nu = 1
// made entries infinite or NaN, and the database could no longer load).
//
// The input picks a rule and its parameters (edge values of each range
// mostly, raw doubles sometimes), then a sequence of operations on a
// two-entry table: a batch of returns (edge values: +-1e100, 0, tiny,
// huge; or raw doubles within 1e100), or a restore of a state made from
// the bytes (accepted or not by `CheckEntryState`). Invariants:
//  - the rule's own beta, before the table's guard, is in [0, 1] (the guard
//    must never be what keeps an entry valid);
//  - after every operation, every entry passes `CheckEntryState`: what the
//    server keeps is what it can load and update;
//  - at the end the table goes through a real SQLite file and loads back
//    whole and bit for bit.
// A failure aborts, and libFuzzer keeps the input.

#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

#include "core/registry.h"
#include "server/store/estimator_store.h"

namespace ccbeta {
namespace {

void Check(bool ok, const std::string& what) {
  if (!ok) {
    std::fprintf(stderr, "rule_fuzzer: invariant broken: %s\n", what.c_str());
    std::abort();
  }
}

class Bytes {
 public:
  Bytes(const uint8_t* data, size_t size) : data_(data), size_(size) {}
  bool empty() const { return pos_ >= size_; }
  uint8_t Byte() { return pos_ < size_ ? data_[pos_++] : 0; }
  uint64_t Bits() {
    uint64_t bits = 0;
    for (int i = 0; i < 8; ++i) bits = bits << 8 | Byte();
    return bits;
  }
  double Raw() {
    const uint64_t bits = Bits();
    double d;
    std::memcpy(&d, &bits, sizeof d);
    return d;
  }

 private:
  const uint8_t* data_;
  size_t size_;
  size_t pos_ = 0;
};

// A value for a parameter of range [low, high] (ends open or not): an edge,
// just inside an open end, the default, or raw bytes.
double ParamValue(Bytes& in, const ParamSpec& spec) {
  const double tiny = std::numeric_limits<double>::denorm_min();
  switch (in.Byte() % 10) {
    case 0: return spec.low_open ? std::nextafter(spec.low, spec.high) : spec.low;
    case 1: return spec.high_open ? std::nextafter(spec.high, spec.low) : spec.high;
    case 2: return spec.low + tiny;
    case 3: return 1e-300;
    case 4: return 1e-12;
    case 5: return 1.0 - 1e-16;
    case 6: return spec.default_value;
    case 7: return 0.5;
    default: return in.Raw();
  }
}

absl::StatusOr<StepSizeRule> MakeRule(Bytes& in) {
  const absl::Span<const ParamRuleKind> kinds = ParamRuleKinds();
  const size_t pick = in.Byte() % (kinds.size() + 3);
  if (pick == kinds.size()) {
    CcBetaRule::Params p;
    const ParamSpec k{"k", 0.9, 0, 1, false, false, ""};
    const ParamSpec beta{"beta", 0.5, 0, 1, false, false, ""};
    p.k = ParamValue(in, k);
    p.min_beta = ParamValue(in, beta);
    p.max_beta = ParamValue(in, beta);
    p.normalisation = in.Byte() % 2 ? CcBetaRule::Normalisation::kRaw
                                    : CcBetaRule::Normalisation::kSign;
    p.weighting = in.Byte() % 2 ? CcBetaRule::Weighting::kCc2 : CcBetaRule::Weighting::kCc;
    absl::StatusOr<CcBetaRule> r = CcBetaRule::Create(p);
    if (!r.ok()) return r.status();
    return StepSizeRule(*r);
  }
  if (pick == kinds.size() + 1) {
    absl::StatusOr<FixedRule> r =
        FixedRule::Create(ParamValue(in, {"beta", 0.1, 0, 1, true, false, ""}));
    if (!r.ok()) return r.status();
    return StepSizeRule(*r);
  }
  if (pick == kinds.size() + 2) return StepSizeRule(*ReducingRule::Create());
  NamedParams params;
  for (const ParamSpec& spec : kinds[pick].params) {
    if (in.Byte() % 4 != 0) params.emplace_back(std::string(spec.name), ParamValue(in, spec));
  }
  return MakeParamRule(kinds[pick].name, params);
}

double Return(Bytes& in, double estimate) {
  const double tiny = std::numeric_limits<double>::denorm_min();
  switch (in.Byte() % 12) {
    case 0: return kMaxMagnitude;
    case 1: return -kMaxMagnitude;
    case 2: return 0.0;
    case 3: return tiny;
    case 4: return -tiny;
    case 5: return estimate;
    case 6: return std::nextafter(estimate, kMaxMagnitude);
    case 7: return 1e99;
    case 8: return static_cast<double>(static_cast<int8_t>(in.Byte()));
    default: {
      const double d = in.Raw();
      if (!std::isfinite(d)) return 0.0;
      return std::fabs(d) <= kMaxMagnitude ? d : std::fmod(d, kMaxMagnitude);
    }
  }
}

std::string Describe(const StepSizeRule& rule, const EntryState& e) {
  char buffer[512];
  std::snprintf(buffer, sizeof buffer,
                "%s: estimate %.17g beta %.17g cc %.17g variance %.17g count %llu state "
                "[%.17g %.17g %.17g]",
                DescribeRule(rule).c_str(), e.estimate, e.beta, e.cc, e.variance,
                static_cast<unsigned long long>(e.count), e.rule_state[0], e.rule_state[1],
                e.rule_state[2]);
  return buffer;
}

void RoundTripThroughSqlite(const TableConfig& config, const EstimatorTable& table) {
  // Never destroyed, so that the atexit handler that removes the files can use it.
  static const std::string& path = *[] {
    auto* made = new std::string("/tmp/rule_fuzzer_" + std::to_string(::getpid()) + ".db");
    std::atexit([] { store::EstimatorStore::RemoveFiles(path); });
    return made;
  }();
  store::EstimatorStore::RemoveFiles(path);
  EstimatorRegistry live({});
  Check(live.CreateTable(config).ok(), "the table can be created");
  std::vector<std::pair<uint64_t, EntryState>> entries;
  for (uint64_t k = 0; k < table.size(); ++k) entries.emplace_back(k, table.entry(k));
  Check(live.RestoreEntries(config.name, entries).ok(),
        "every entry an update left is a state RestoreEntries takes");
  {
    // synchronous=off: the file's content is what is tested, not its fsync.
    auto store = store::EstimatorStore::Open({path, store::EstimatorStore::Synchronous::kOff});
    Check(store.ok(), "the store opens");
    EstimatorRegistry::Cut cut;
    live.TakeCut(cut);
    Check((*store)->Write(cut).ok(), "the cut is written");
  }
  auto store = store::EstimatorStore::Open({path});
  Check(store.ok(), "the store opens again");
  EstimatorRegistry loaded({});
  Check((*store)->LoadInto(loaded).ok(), "the file loads");
  absl::StatusOr<TableInfo> info = loaded.GetTable(config.name);
  Check(info.ok() && info->damage.empty(), "the table loads whole: " +
                                               (info.ok() ? info->damage : std::string("gone")));
  absl::StatusOr<std::vector<EntryState>> back = loaded.Read(config.name, 0, table.size());
  Check(back.ok() && std::memcmp(back->data(), table.entries().data(),
                                 table.size() * sizeof(EntryState)) == 0,
        "the table loads back bit for bit");
}

}  // namespace
}  // namespace ccbeta

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace ccbeta;
  Bytes in(data, size);
  absl::StatusOr<StepSizeRule> rule = MakeRule(in);
  if (!rule.ok()) return 0;
  TableConfig config;
  config.name = "t";
  config.shape = {2};
  config.rule = *rule;
  absl::StatusOr<EstimatorTable> table = EstimatorTable::Create(2, *rule, 0.0);
  Check(table.ok(), "a two-entry table is made");
  for (int op = 0; op < 64 && !in.empty(); ++op) {
    if (in.Byte() % 8 == 0) {  // a restore of any state
      EntryState s;
      s.estimate = in.Byte() % 2 ? in.Raw() : Return(in, 0);
      s.beta = in.Byte() % 2 ? in.Raw() : in.Byte() / 255.0;
      s.cc = in.Byte() % 2 ? in.Raw() : 0.0;
      s.variance = in.Byte() % 2 ? in.Raw() : 0.0;
      s.count = in.Byte() % 2 ? in.Byte() : in.Bits();
      for (double& r : s.rule_state) r = in.Byte() % 2 ? in.Raw() : in.Byte() % 3 - 1.0;
      const uint64_t key = in.Byte() % 2;
      const EntryState before = table->entry(key);
      if (!table->Restore(key, s).ok()) {
        Check(std::memcmp(&before, &table->entry(key), sizeof before) == 0,
              "a refused restore changes nothing");
      }
      continue;
    }
    std::vector<uint64_t> keys;
    std::vector<double> values;
    for (int n = 1 + in.Byte() % 4; n > 0; --n) {
      keys.push_back(in.Byte() % 2);
      values.push_back(Return(in, table->entry(keys.back()).estimate));
    }
    // The rule's own beta, without the table's guard, entry by entry.
    for (size_t i = 0; i < keys.size(); ++i) {
      EntryState copy = table->entry(keys[i]);
      const double beta = std::visit(
          [&](const auto& r) { return r.NextBeta(copy, values[i] - copy.estimate); }, *rule);
      Check(beta >= 0.0 && beta <= 1.0,
            "the rule's beta is in [0, 1]: " + std::to_string(beta) + " from " +
                Describe(*rule, table->entry(keys[i])));
      // (Only the first pair is exact: the later ones see the earlier ones'
      // effects in the table, not in this copy.)
      break;
    }
    Check(table->Apply(keys, values).ok(), "a batch of returns within 1e100 applies");
    for (uint64_t k = 0; k < 2; ++k) {
      absl::Status s = CheckEntryState(*rule, table->entry(k));
      Check(s.ok(), std::string(s.message()) + ": " + Describe(*rule, table->entry(k)));
    }
  }
  RoundTripThroughSqlite(config, *table);
  return 0;
}
