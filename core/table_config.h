// `TableConfig`: what a named table is (name, shape, rule, initial estimate,
// description), with the validation every entry point shares.

#ifndef CCBETA_CORE_TABLE_CONFIG_H_
#define CCBETA_CORE_TABLE_CONFIG_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "core/step_size_rule.h"

namespace ccbeta {

inline constexpr size_t kMaxDescriptionBytes = 1024;
inline constexpr size_t kMaxProducerIdBytes = 128;

struct TableConfig {
  std::string name;
  std::vector<uint32_t> shape;
  StepSizeRule rule = *CcBetaRule::Create({});
  double initial_estimate = 0.0;
  std::string description;
};

// OK for `[a-z][a-z0-9_.-]{0,62}`; InvalidArgument naming the problem.
absl::Status ValidateTableName(absl::string_view name);

// OK for 1-128 bytes; InvalidArgument otherwise.
absl::Status ValidateProducerId(absl::string_view producer_id);

// The registry keeps a producer's seqs under a key: its id, or, for a
// session bound to one table in a cluster, `TableProducerKey` ("table/id":
// table names have no '/', so the key is never another table's), so that
// each table's seqs are its own and can travel with it.
inline constexpr size_t kMaxProducerKeyBytes = 63 + 1 + kMaxProducerIdBytes;
std::string TableProducerKey(absl::string_view table, absl::string_view producer_id);
// The table of a `TableProducerKey`-made key (empty for any other key).
absl::string_view TableOfProducerKey(absl::string_view key);
// OK for 1 to kMaxProducerKeyBytes bytes; InvalidArgument otherwise.
absl::Status ValidateProducerKey(absl::string_view key);

// The number of entries of `shape`, after checking it: InvalidArgument for an
// empty shape or a zero dimension, ResourceExhausted above `max_entries`.
absl::StatusOr<uint64_t> ShapeEntries(const std::vector<uint32_t>& shape, uint64_t max_entries);

// Everything about `config` except the rule (already validated by its
// factory): name, shape against `max_entries`, finite initial estimate,
// description length.
absl::Status ValidateTableConfig(const TableConfig& config, uint64_t max_entries);

// Same name, shape, rule (bit-identical parameters), initial estimate and
// description.
bool SameConfig(const TableConfig& a, const TableConfig& b);

// What differs between a table's configuration and one asked for, as a
// user should read it ("its shape is 16x4, not 16x5"; every difference,
// joined by "; "). Empty if they are the same (SameConfig).
std::string ConfigDifference(const TableConfig& existing, const TableConfig& asked);

}  // namespace ccbeta

#endif  // CCBETA_CORE_TABLE_CONFIG_H_
