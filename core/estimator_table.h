// `EstimatorTable` is a fixed-size array of estimates, all managed by one
// step-size rule, updated in batches of (key, return) pairs.
//
// A batch is all or nothing: it is validated completely (every key in range,
// every return finite) before the first entry changes, so a rejected batch
// leaves the table exactly as it was. Within a batch, pairs apply in order; a
// key that appears twice is updated twice.
//
// The batch kernel is a template instantiated once per rule: the rule is
// chosen with one `std::visit` per batch, and the inner loop has no virtual
// call, no allocation and no branch that depends on the data beyond the
// rule's own arithmetic.
//
// Thread-compatible: const methods may run concurrently; anything that
// mutates needs external synchronisation (the service holds a per-table
// lock).
//
// Example:
//
//   absl::StatusOr<EstimatorTable> table =
//       EstimatorTable::Create(1024 * 4, *CcBetaRule::Create({}), 0.0);
//   std::vector<uint64_t> keys = {7, 9};
//   std::vector<double> returns = {0.5, -1.0};
//   absl::Status status = table->Apply(keys, returns);
//   double q7 = table->entry(7).estimate;  // 0.5: the first update takes beta = 1

#ifndef CCBETA_CORE_ESTIMATOR_TABLE_H_
#define CCBETA_CORE_ESTIMATOR_TABLE_H_

#include <cstdint>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "core/entry_state.h"
#include "core/huge_page_allocator.h"
#include "core/step_size_rule.h"

namespace ccbeta {

// Where `EstimatorTable::Apply` writes what each update did, one element per
// pair of the batch. Either every span has the batch's length, or every span
// is empty (nothing is written).
struct UpdateOutputs {
  absl::Span<double> estimates;  // Q_i after the update
  absl::Span<double> betas;      // beta_i used
  absl::Span<double> ccs;        // cc_i (0 for rules without one)
  absl::Span<uint64_t> counts;   // the entry's update count after the update
};

// OK when `state` is one an entry of a table with `rule` can hold: every
// number finite and in its range (|estimate| <= 1e100, beta in [0, 1],
// variance >= 0, count <= 2^62, a never-updated entry all zero but its
// estimate, the rule's own state consistent), and, with `try_next_update`,
// the next update from it by the most distant returns stays so.
// InvalidArgument saying what is wrong otherwise. Restores and loads go
// through it: nothing the server keeps can then become infinite or NaN.
absl::Status CheckEntryState(const StepSizeRule& rule, const EntryState& state,
                             bool try_next_update = true);

// OutOfRange: "key K at index I is out of range: the table has N entries",
// the message every batch and key-list check gives.
absl::Status KeyOutOfRangeError(uint64_t key, size_t index, uint64_t entries);

// An array of entries in huge pages where the kernel has them: a big table
// fills in far fewer page faults (a 16M-entry table in 512 instead of
// 262,144), and its random updates miss the TLB less.
using EntryArray = std::vector<EntryState, HugePageAllocator<EntryState>>;

class EstimatorTable {
 public:
  // A table of `entries` entries (at least 1), each starting at
  // `initial_estimate` (finite) with count 0. InvalidArgument otherwise;
  // ResourceExhausted when the memory cannot be had.
  static absl::StatusOr<EstimatorTable> Create(uint64_t entries, StepSizeRule rule,
                                               double initial_estimate);

  EstimatorTable(EstimatorTable&&) = default;
  EstimatorTable& operator=(EstimatorTable&&) = default;

  uint64_t size() const { return entries_.size(); }
  const StepSizeRule& rule() const { return rule_; }
  double initial_estimate() const { return initial_estimate_; }
  // Updates applied since creation or the last `Reset`, over all entries.
  uint64_t total_updates() const { return total_updates_; }

  // Requires `key < size()`.
  const EntryState& entry(uint64_t key) const { return entries_[key]; }
  absl::Span<const EntryState> entries() const { return entries_; }

  // Checks a batch without applying it. OK, or
  //  - InvalidArgument: `keys` and `values` differ in length, outputs of the
  //    wrong length, or a return that is NaN or infinite (naming its index);
  //  - OutOfRange: a key >= size() (naming its index and the size).
  absl::Status Validate(absl::Span<const uint64_t> keys, absl::Span<const double> values,
                        const UpdateOutputs& outputs = {}) const;

  // Validates, then applies the batch in order and fills `outputs`. On any
  // error (those of `Validate`) nothing changes.
  absl::Status Apply(absl::Span<const uint64_t> keys, absl::Span<const double> values,
                     const UpdateOutputs& outputs = {});

  // Every entry back to its initial state; total_updates() to 0.
  void Reset();

  // Overwrites one entry, as when loading persisted state; `total_updates()`
  // is not changed (the caller restores it with `set_total_updates`).
  // OutOfRange for a bad key; InvalidArgument for a state the rule cannot
  // produce (`CheckEntryState`; `trusted`, for what this program wrote
  // itself, skips the trial update: loading a large table stays fast).
  absl::Status Restore(uint64_t key, const EntryState& state, bool trusted = false);
  void set_total_updates(uint64_t total) { total_updates_ = total; }
  // Overwrites one entry unchecked: a damaged table's stored entry, kept as
  // it is so that it can be read, never updated. Requires `key < size()`.
  void LoadDamaged(uint64_t key, const EntryState& state) { entries_[key] = state; }

 private:
  EstimatorTable(EntryArray entries, StepSizeRule rule, double initial_estimate)
      : entries_(std::move(entries)), rule_(std::move(rule)),
        initial_estimate_(initial_estimate) {}

  EntryArray entries_;
  StepSizeRule rule_;
  double initial_estimate_;
  uint64_t total_updates_ = 0;
};

}  // namespace ccbeta

#endif  // CCBETA_CORE_ESTIMATOR_TABLE_H_
