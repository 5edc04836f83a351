#include "server/estimator/estimator_table.h"

#include <cmath>
#include <cstring>
#include <new>

#include "absl/strings/str_cat.h"

namespace ccbeta {
namespace {

// True for NaN, +-Inf and anything beyond kMaxMagnitude (written so that
// NaN fails the comparison); a scan over a batch vectorises.
inline bool OutOfBounds(double value) { return !(std::fabs(value) <= kMaxMagnitude); }

constexpr size_t kPrefetchDistance = 8;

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
    const double error = values[i] - entry.estimate;
    const double beta = rule.NextBeta(entry, error);
    entry.estimate += beta * error;
    entry.variance = (1.0 - beta) * (entry.variance + beta * error * error);
    entry.beta = beta;
    ++entry.count;
    if constexpr (kWriteOutputs) {
      out.estimates[i] = entry.estimate;
      out.betas[i] = beta;
      out.ccs[i] = entry.cc;
      out.counts[i] = entry.count;
    }
  }
}

EntryState InitialEntry(double initial_estimate) {
  EntryState entry;
  entry.estimate = initial_estimate;
  return entry;
}

}  // namespace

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
        "initial_estimate must be finite and at most 1e100 in magnitude, got ", initial_estimate));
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
            absl::StrCat("value at index ", i, " is ", values[i],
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

absl::Status EstimatorTable::Restore(uint64_t key, const EntryState& state) {
  if (key >= size()) {
    return absl::OutOfRangeError(
        absl::StrCat("key ", key, " is out of range: the table has ", size(), " entries"));
  }
  if (OutOfBounds(state.estimate)) {
    return absl::InvalidArgumentError(absl::StrCat("restored estimate for key ", key,
                                                   " is not finite or beyond 1e100 in magnitude"));
  }
  entries_[key] = state;
  return absl::OkStatus();
}

}  // namespace ccbeta
