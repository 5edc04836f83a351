#include "core/estimator_table.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <new>
#include <string>
#include <type_traits>

#include "absl/strings/str_cat.h"
#include "absl/strings/string_view.h"
#include "base/numbers.h"

namespace ccbeta {
namespace {

// True for NaN, +-Inf and anything beyond kMaxMagnitude (written so that
// NaN fails the comparison); a scan over a batch vectorises.
inline bool OutOfBounds(double value) { return !(std::fabs(value) <= kMaxMagnitude); }

constexpr size_t kPrefetchDistance = 8;

// One update of one entry by return `value`: what the kernel does per pair,
// and what `CheckEntryState` tries on a restored state. Returns beta.
template <class Rule>
inline double UpdateEntry(const Rule& rule, EntryState& entry, double value) {
  const double before = entry.estimate;
  const double error = value - before;
  // The guard that keeps every entry loadable whatever a rule computes
  // (every rule's beta lies in [0, 1] for all its parameters, which the
  // rule fuzzer checks): beta into [0, 1], NaN to 0; the estimate between
  // the old one and the return, so rounding in Q + beta * D cannot carry it
  // past 1e100. Branch-free: a handful of min/max instructions.
  const double beta = std::min(1.0, std::max(0.0, rule.NextBeta(entry, error)));
  entry.estimate =
      std::min(std::max(before + beta * error, std::min(before, value)), std::max(before, value));
  entry.variance = (1.0 - beta) * (entry.variance + beta * error * error);
  entry.beta = beta;
  ++entry.count;
  return beta;
}

template <class Rule, bool kWriteOutputs>
void ApplyKernel(const Rule& table_rule, EntryState* entries, const uint64_t* keys,
                 const double* values, size_t n, const UpdateOutputs& out) {
  // A local copy: the compiler cannot otherwise rule out that the entries
  // alias the rule, and would reload every parameter after every store.
  const Rule rule = table_rule;
  for (size_t i = 0; i < n; ++i) {
    // Random keys into a table larger than the cache miss on every entry;
    // asking for the line a few updates ahead overlaps those misses. (Past
    // the end of the batch it would read `keys` out of bounds: stop there.)
    if (i + kPrefetchDistance < n) {
      __builtin_prefetch(&entries[keys[i + kPrefetchDistance]], /*rw=*/1);
    }
    EntryState& entry = entries[keys[i]];
    const double beta = UpdateEntry(rule, entry, values[i]);
    if constexpr (kWriteOutputs) {
      out.estimates[i] = entry.estimate;
      out.betas[i] = beta;
      out.ccs[i] = entry.cc;
      out.counts[i] = entry.count;
    }
  }
}

// Bounds of what an update can leave in an entry: an error D = z - Q is at
// most 2e100 in magnitude, so a trace of errors (h, a mean error) is too, and
// a mean of products of two (a variance, v) at most 4e200; the slack covers
// rounding. ccBeta's raw sums grow to 2^64 * 4e200 at k = 1.
constexpr double kMaxError = 2.000001e100;
constexpr double kMaxSquare = 4.000001e200;
constexpr double kMaxSum = 1e250;
constexpr uint64_t kMaxCount = uint64_t{1} << 62;
// A restored count leaves 2^61 updates before kMaxCount (centuries at any
// rate), so that no run of updates after a restore passes it.
constexpr uint64_t kMaxRestoredCount = uint64_t{1} << 61;

bool Within(double x, double low, double high) { return x >= low && x <= high; }  // NaN: false

// The rule's own invariants on an entry updated at least once; empty when
// they hold, else what is wrong.
std::string RuleStateProblem(const StepSizeRule& rule, const EntryState& e) {
  const double* r = e.rule_state;
  auto bad = [](bool wrong, absl::string_view what) { return wrong ? std::string(what) : ""; };
  return std::visit(
      [&](const auto& rule) -> std::string {
        using R = std::decay_t<decltype(rule)>;
        if constexpr (std::is_same_v<R, CcBetaRule>) {
          const bool sign = rule.params().normalisation == CcBetaRule::Normalisation::kSign;
          return bad(!Within(e.cc, -1.000001, 1.000001) || !Within(r[0], 0, kMaxSum) ||
                         !Within(r[1], -kMaxSum, kMaxSum) ||
                         (sign ? !(r[2] == -1 || r[2] == 0 || r[2] == 1)
                               : !Within(r[2], -kMaxError, kMaxError)),
                     "its ccBeta sums, previous error or cc are impossible");
        } else if constexpr (std::is_same_v<R, KestenRule>) {
          return bad(e.cc != 0 || !Within(r[0], 1, static_cast<double>(e.count)) ||
                         r[0] != std::floor(r[0]) || !Within(r[1], -kMaxError, kMaxError) ||
                         r[2] != 0,
                     "its Kesten counter or previous error is impossible");
        } else if constexpr (std::is_same_v<R, IdbdRule> || std::is_same_v<R, AutostepRule> ||
                             std::is_same_v<R, DeltaBarDeltaRule> ||
                             std::is_same_v<R, RmsPropRule> || std::is_same_v<R, AdamRule>) {
          // [0] beta or log beta or a mean, [1] a trace or mean square, [2] v.
          bool wrong = e.cc != 0;
          if constexpr (std::is_same_v<R, IdbdRule>) {
            wrong |= !Within(r[0], std::log(rule.values()[2]) - 1e-9,
                             std::log(rule.values()[3]) + 1e-9) ||
                     !Within(r[1], -kMaxError, kMaxError) || r[2] != 0;
          } else if constexpr (std::is_same_v<R, AutostepRule>) {
            wrong |= !Within(r[0], 0, 1) || !Within(r[1], -kMaxError, kMaxError) ||
                     !Within(r[2], 0, kMaxSquare);
          } else if constexpr (std::is_same_v<R, DeltaBarDeltaRule>) {
            wrong |= !Within(r[0], 0, 1) || !Within(r[1], -kMaxError, kMaxError) || r[2] != 0;
          } else if constexpr (std::is_same_v<R, RmsPropRule>) {
            wrong |= !Within(r[0], 0, kMaxSquare) || r[1] != 0 || r[2] != 0;
          } else {
            wrong |= !Within(r[0], -kMaxError, kMaxError) || !Within(r[1], 0, kMaxSquare) ||
                     r[2] != 0;
          }
          return bad(wrong, "its rule state is impossible for the rule");
        } else if constexpr (std::is_same_v<R, OsaRule>) {
          return bad(e.cc != 0 || !Within(r[0], -kMaxError, kMaxError) ||
                         !Within(r[1], 0, kMaxSquare) || !Within(r[2], 0, 1.000001),
                     "its OSA bias, delta or lambda is impossible");
        } else if constexpr (std::is_same_v<R, CcPersistRule>) {
          return bad(!Within(e.cc, 0, kMaxSum) || !Within(r[0], -kMaxError, kMaxError) ||
                         !Within(r[1], 0, kMaxSquare) || !Within(r[2], -kMaxError, kMaxError),
                     "its ccPersist means or cc are impossible");
        } else {
          // Schedules keep no state.
          return bad(e.cc != 0 || r[0] != 0 || r[1] != 0 || r[2] != 0,
                     "the rule keeps no state, but the entry holds some");
        }
      },
      rule);
}

std::string StateProblem(const StepSizeRule& rule, const EntryState& e) {
  if (!(std::fabs(e.estimate) <= kMaxMagnitude)) {
    return "its estimate is not finite or beyond 1e100 in magnitude";
  }
  if (!Within(e.beta, 0, 1)) return "its beta is not in [0, 1]";
  if (!Within(e.variance, 0, kMaxSquare)) return "its variance is negative or not finite";
  if (e.count > kMaxCount) return "its count is beyond 2^62";
  if (e.count == 0) {
    return e.beta == 0 && e.cc == 0 && e.variance == 0 && e.rule_state[0] == 0 &&
                   e.rule_state[1] == 0 && e.rule_state[2] == 0
               ? ""
               : "it was never updated (count 0), yet holds a beta, cc, variance or rule state";
  }
  return RuleStateProblem(rule, e);
}

EntryState InitialEntry(double initial_estimate) {
  EntryState entry;
  entry.estimate = initial_estimate;
  return entry;
}

}  // namespace

absl::Status CheckEntryState(const StepSizeRule& rule, const EntryState& state,
                             bool try_next_update) {
  std::string problem = StateProblem(rule, state);
  // And the next update from it, by the most distant returns and by a
  // return equal to the estimate: it must stay a state the rule can have.
  for (const double value : {kMaxMagnitude, -kMaxMagnitude, state.estimate, 0.0}) {
    if (!problem.empty() || !try_next_update) break;
    if (state.count > kMaxRestoredCount) {
      problem = "its count is beyond 2^61, the most a restored entry may have";
      break;
    }
    EntryState next = state;
    std::visit([&](const auto& r) { UpdateEntry(r, next, value); }, rule);
    if (std::string after = StateProblem(rule, next); !after.empty()) {
      problem = absl::StrCat("an update by ", value, " would leave it invalid: ", after);
    }
  }
  if (problem.empty()) return absl::OkStatus();
  return absl::InvalidArgumentError(
      absl::StrCat("not a state the table's rule ", RuleName(rule), " can produce: ", problem));
}

absl::Status KeyOutOfRangeError(uint64_t key, size_t index, uint64_t entries) {
  return absl::OutOfRangeError(absl::StrCat("key ", key, " at index ", index,
                                            " is out of range: the table has ", entries,
                                            " entries"));
}

absl::StatusOr<EstimatorTable> EstimatorTable::Create(uint64_t entries, StepSizeRule rule,
                                                      double initial_estimate) {
  if (entries == 0) {
    return absl::InvalidArgumentError("a table needs at least one entry");
  }
  if (OutOfBounds(initial_estimate)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "initial_estimate must be finite and at most 1e100 in magnitude, got ",
        ShortestDouble(initial_estimate)));
  }
  EntryArray states;
  try {
    states.assign(entries, InitialEntry(initial_estimate));
  } catch (const std::bad_alloc&) {
    return absl::ResourceExhaustedError(
        absl::StrCat("no memory for ", entries, " entries (", entries * sizeof(EntryState),
                     " bytes)"));
  } catch (const std::length_error&) {
    return absl::ResourceExhaustedError(absl::StrCat("too many entries: ", entries));
  }
  return EstimatorTable(std::move(states), std::move(rule), initial_estimate);
}

absl::Status EstimatorTable::Validate(absl::Span<const uint64_t> keys,
                                      absl::Span<const double> values,
                                      const UpdateOutputs& outputs) const {
  const size_t n = keys.size();
  if (values.size() != n) {
    return absl::InvalidArgumentError(absl::StrCat(
        "keys and values differ in length: ", n, " keys, ", values.size(), " values"));
  }
  const bool no_outputs = outputs.estimates.empty() && outputs.betas.empty() &&
                          outputs.ccs.empty() && outputs.counts.empty();
  const bool full_outputs = outputs.estimates.size() == n && outputs.betas.size() == n &&
                            outputs.ccs.size() == n && outputs.counts.size() == n;
  if (!no_outputs && !full_outputs) {
    return absl::InvalidArgumentError("outputs must all be empty or all match the batch");
  }
  // Both scans are branch-free reductions; the loops that name the culprit
  // run only when there is one.
  uint64_t max_key = 0;
  bool any_non_finite = false;
  for (size_t i = 0; i < n; ++i) {
    max_key = std::max(max_key, keys[i]);
    any_non_finite |= OutOfBounds(values[i]);
  }
  if (n > 0 && max_key >= size()) {
    for (size_t i = 0; i < n; ++i) {
      if (keys[i] >= size()) {
        return KeyOutOfRangeError(keys[i], i, size());
      }
    }
  }
  if (any_non_finite) {
    for (size_t i = 0; i < n; ++i) {
      if (OutOfBounds(values[i])) {
        return absl::InvalidArgumentError(
            absl::StrCat("value at index ", i, " is ", ShortestDouble(values[i]),
                         ": values must be finite and at most 1e100 in magnitude"));
      }
    }
  }
  return absl::OkStatus();
}

absl::Status EstimatorTable::Apply(absl::Span<const uint64_t> keys,
                                   absl::Span<const double> values,
                                   const UpdateOutputs& outputs) {
  if (absl::Status status = Validate(keys, values, outputs); !status.ok()) return status;
  const bool write_outputs = !outputs.estimates.empty();
  std::visit(
      [&](const auto& rule) {
        if (write_outputs) {
          ApplyKernel<std::decay_t<decltype(rule)>, true>(rule, entries_.data(), keys.data(),
                                                          values.data(), keys.size(), outputs);
        } else {
          ApplyKernel<std::decay_t<decltype(rule)>, false>(
              rule, entries_.data(), keys.data(), values.data(), keys.size(), outputs);
        }
      },
      rule_);
  total_updates_ += keys.size();
  return absl::OkStatus();
}

void EstimatorTable::Reset() {
  std::fill(entries_.begin(), entries_.end(), InitialEntry(initial_estimate_));
  total_updates_ = 0;
}

absl::Status EstimatorTable::Restore(uint64_t key, const EntryState& state, bool trusted) {
  if (key >= size()) {
    return absl::OutOfRangeError(
        absl::StrCat("key ", key, " is out of range: the table has ", size(), " entries"));
  }
  if (absl::Status s = CheckEntryState(rule_, state, /*try_next_update=*/!trusted); !s.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("entry for key ", key, ": ", s.message()));
  }
  entries_[key] = state;
  return absl::OkStatus();
}

}  // namespace ccbeta
