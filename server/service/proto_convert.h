// Conversions between the wire messages of ccbeta.v1 and the core's types.
// Rule parameters left unset on the wire take their defaults (the papers'; see
// docs/RULES.md), and replies carry every parameter.

#ifndef CCBETA_SERVER_SERVICE_PROTO_CONVERT_H_
#define CCBETA_SERVER_SERVICE_PROTO_CONVERT_H_

#include <cstdint>

#include "absl/status/statusor.h"
#include "ccbeta/v1/ccbeta.pb.h"
#include "core/registry.h"

namespace ccbeta::service {

// InvalidArgument for a bad rule parameter or an unknown enum value.
absl::StatusOr<StepSizeRule> RuleFromProto(const v1::Rule& rule);
void RuleToProto(const StepSizeRule& rule, v1::Rule* out);

// Name, shape, rule, initial estimate and description of `table`.
absl::StatusOr<TableConfig> ConfigFromProto(const v1::Table& table);
void TableToProto(const TableInfo& info, v1::Table* out);

void EntryToProto(uint64_t key, const EntryState& state, v1::Entry* out);
// The full state an Entry carries (InvalidArgument without its rule_state);
// the registry checks the numbers.
absl::StatusOr<std::pair<uint64_t, EntryState>> EntryFromProto(const v1::Entry& entry);

}  // namespace ccbeta::service

#endif  // CCBETA_SERVER_SERVICE_PROTO_CONVERT_H_
