// Step-size rules on the wire (v1::Rule), for clients: the kinds the API
// offers, a rule made from a kind and NAME=VALUE parameters, and a one-line
// text. Works on the proto alone (its descriptors), so it knows every rule
// the linked ccbeta.proto defines.
//
//   absl::StatusOr<v1::Rule> rule = MakeWireRule("idbd", {"theta=0.02"});
//   RuleText(*rule)  // "idbd(theta=0.02)"; the server fills in the rest

#ifndef CCBETA_CLIENT_RULES_H_
#define CCBETA_CLIENT_RULES_H_

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "ccbeta/v1/ccbeta.pb.h"

namespace ccbeta {

// The rule kinds, in the proto's order: "ccbeta", "fixed", "reducing", ...
std::vector<std::string> WireRuleKinds();

// The numeric parameters of a kind, in the proto's order (empty for an
// unknown kind).
std::vector<std::string> WireRuleParams(absl::string_view kind);

// A rule of `kind` with each "NAME=VALUE" of `params` set. InvalidArgument
// for an unknown kind, a parameter the kind lacks (naming those it has), a
// repeated one, or a value that is not a number. Ranges are the server's to
// check.
absl::StatusOr<v1::Rule> MakeWireRule(absl::string_view kind,
                                      const std::vector<std::string>& params);

// "ccbeta(k=0.9, min_beta=0.01, max_beta=1, sign, cc)", "fixed(beta=0.1)",
// "reducing(1/i)", "harmonic(a=10)": the parameters that are set.
std::string RuleText(const v1::Rule& rule);

}  // namespace ccbeta

#endif  // CCBETA_CLIENT_RULES_H_
