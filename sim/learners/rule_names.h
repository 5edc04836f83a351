// Step-size rules by the short names the programs take (`--rule`), as the
// core's rule (for an in-process table) and as the API's (for a table in
// ccbetad), the two always alike.

#ifndef CCBETA_SIM_LEARNERS_RULE_NAMES_H_
#define CCBETA_SIM_LEARNERS_RULE_NAMES_H_

#include <string>

#include "absl/status/statusor.h"
#include "ccbeta/v1/ccbeta.pb.h"
#include "core/step_size_rule.h"

namespace ccbeta::learners {

struct RuleChoice {
  StepSizeRule rule;
  v1::Rule wire;
};

// "ccbeta" (the paper's parameters), "ccbeta-cc2", "ccbeta-raw",
// "reducing", "fixed-BETA" (e.g. fixed-0.1), or any other rule of the core
// by its name at its defaults ("ccpersist", "osa", ...; docs/RULES.md).
// InvalidArgument otherwise.
absl::StatusOr<RuleChoice> ParseRule(const std::string& name);

}  // namespace ccbeta::learners

#endif  // CCBETA_SIM_LEARNERS_RULE_NAMES_H_
