#include "core/table_config.h"

#include <cmath>
#include <cstring>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "base/numbers.h"

namespace ccbeta {

absl::Status ValidateTableName(absl::string_view name) {
  if (name.empty()) return absl::InvalidArgumentError("table name is empty");
  if (name.size() > 63) {
    return absl::InvalidArgumentError(
        absl::StrCat("table name is ", name.size(), " bytes long; at most 63"));
  }
  if (!(name[0] >= 'a' && name[0] <= 'z')) {
    return absl::InvalidArgumentError(
        "table name must start with a lowercase letter ([a-z][a-z0-9_.-]{0,62})");
  }
  for (size_t i = 1; i < name.size(); ++i) {
    const char c = name[i];
    const bool ok = (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '_' || c == '.' ||
                    c == '-';
    if (!ok) {
      return absl::InvalidArgumentError(absl::StrCat(
          "table name has a character outside [a-z0-9_.-] at byte ", i));
    }
  }
  return absl::OkStatus();
}

absl::Status ValidateProducerId(absl::string_view producer_id) {
  if (producer_id.empty()) return absl::InvalidArgumentError("producer_id is empty");
  if (producer_id.size() > kMaxProducerIdBytes) {
    return absl::InvalidArgumentError(absl::StrCat("producer_id is ", producer_id.size(),
                                                   " bytes long; at most ",
                                                   kMaxProducerIdBytes));
  }
  return absl::OkStatus();
}

std::string TableProducerKey(absl::string_view table, absl::string_view producer_id) {
  return absl::StrCat(table, "/", producer_id);
}

absl::string_view TableOfProducerKey(absl::string_view key) {
  const size_t slash = key.find('/');
  if (slash == absl::string_view::npos) return {};
  absl::string_view table = key.substr(0, slash);
  return ValidateTableName(table).ok() ? table : absl::string_view();
}

absl::Status ValidateProducerKey(absl::string_view key) {
  if (key.empty()) return absl::InvalidArgumentError("producer_id is empty");
  if (key.size() > kMaxProducerKeyBytes) {
    return absl::InvalidArgumentError(absl::StrCat("producer key is ", key.size(),
                                                   " bytes long; at most ", kMaxProducerKeyBytes));
  }
  return absl::OkStatus();
}

absl::StatusOr<uint64_t> ShapeEntries(const std::vector<uint32_t>& shape, uint64_t max_entries) {
  if (shape.empty()) return absl::InvalidArgumentError("shape has no dimensions");
  uint64_t entries = 1;
  for (size_t i = 0; i < shape.size(); ++i) {
    if (shape[i] == 0) {
      return absl::InvalidArgumentError(absl::StrCat("shape dimension ", i, " is 0"));
    }
    // entries <= max_entries <= 2^64 / 2^32 keeps the product from overflowing.
    if (entries > max_entries || shape[i] > max_entries / entries) {
      return absl::ResourceExhaustedError(absl::StrCat(
          "shape has more entries than this server's limit of ", max_entries));
    }
    entries *= shape[i];
  }
  return entries;
}

absl::Status ValidateTableConfig(const TableConfig& config, uint64_t max_entries) {
  if (absl::Status s = ValidateTableName(config.name); !s.ok()) return s;
  if (absl::StatusOr<uint64_t> e = ShapeEntries(config.shape, max_entries); !e.ok()) {
    return e.status();
  }
  if (!(std::fabs(config.initial_estimate) <= kMaxMagnitude)) {
    return absl::InvalidArgumentError(
        absl::StrCat("initial_estimate must be finite and at most 1e100 in magnitude, got ",
                     ShortestDouble(config.initial_estimate)));
  }
  if (config.description.size() > kMaxDescriptionBytes) {
    return absl::InvalidArgumentError(absl::StrCat("description is ", config.description.size(),
                                                   " bytes; at most ", kMaxDescriptionBytes));
  }
  return absl::OkStatus();
}

std::string ConfigDifference(const TableConfig& existing, const TableConfig& asked) {
  std::vector<std::string> differences;
  if (existing.name != asked.name) {
    differences.push_back(absl::StrCat("its name is \"", existing.name, "\""));
  }
  if (existing.shape != asked.shape) {
    differences.push_back(absl::StrCat("its shape is ", absl::StrJoin(existing.shape, "x"),
                                       ", not ", absl::StrJoin(asked.shape, "x")));
  }
  if (!SameRule(existing.rule, asked.rule)) {
    const std::string has = DescribeRule(existing.rule), wants = DescribeRule(asked.rule);
    differences.push_back(has != wants ? absl::StrCat("its rule is ", has, ", not ", wants)
                                       : absl::StrCat("its rule's parameters differ in the last "
                                                      "digits (", has, ")"));
  }
  if (std::memcmp(&existing.initial_estimate, &asked.initial_estimate, sizeof(double)) != 0) {
    differences.push_back(absl::StrCat("its initial_estimate is ",
                                       ShortestDouble(existing.initial_estimate), ", not ",
                                       ShortestDouble(asked.initial_estimate)));
  }
  if (existing.description != asked.description) {
    differences.push_back("its description differs");
  }
  return absl::StrJoin(differences, "; ");
}

bool SameConfig(const TableConfig& a, const TableConfig& b) { return ConfigDifference(a, b).empty(); }

}  // namespace ccbeta
