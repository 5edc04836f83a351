#include "sim/learners/rule_names.h"

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "client/rules.h"

namespace ccbeta::learners {

absl::StatusOr<RuleChoice> ParseRule(const std::string& name) {
  RuleChoice c{*CcBetaRule::Create({}), v1::Rule()};
  if (name == "ccbeta" || name == "ccbeta-cc2" || name == "ccbeta-raw") {
    CcBetaRule::Params p;
    v1::CcBetaRule* w = c.wire.mutable_ccbeta();
    if (name == "ccbeta-cc2") {
      p.weighting = CcBetaRule::Weighting::kCc2;
      w->set_weighting(v1::WEIGHTING_CC2);
    }
    if (name == "ccbeta-raw") {
      p.normalisation = CcBetaRule::Normalisation::kRaw;
      w->set_normalisation(v1::NORMALISATION_RAW);
    }
    c.rule = *CcBetaRule::Create(p);
    return c;
  }
  if (name == "reducing") {
    c.rule = *ReducingRule::Create();
    c.wire.mutable_reducing();
    return c;
  }
  double beta;
  if (name.rfind("fixed-", 0) == 0 && absl::SimpleAtod(name.substr(6), &beta)) {
    absl::StatusOr<FixedRule> fixed = FixedRule::Create(beta);
    if (!fixed.ok()) return fixed.status();
    c.rule = *fixed;
    c.wire.mutable_fixed()->set_beta(beta);
    return c;
  }
  // Every other rule of the core by its name, at its defaults; on the wire
  // its parameters are left unset, which the server reads as the same
  // defaults.
  for (const ParamRuleKind& kind : ParamRuleKinds()) {
    if (name != kind.name) continue;
    absl::StatusOr<StepSizeRule> rule = MakeParamRule(kind.name, {});
    absl::StatusOr<v1::Rule> wire = MakeWireRule(kind.name, {});
    if (!rule.ok()) return rule.status();
    if (!wire.ok()) return wire.status();
    c.rule = *std::move(rule);
    c.wire = *std::move(wire);
    return c;
  }
  std::vector<std::string> names = {"ccbeta", "ccbeta-cc2", "ccbeta-raw", "reducing",
                                    "fixed-BETA"};
  for (const ParamRuleKind& kind : ParamRuleKinds()) names.emplace_back(kind.name);
  return absl::InvalidArgumentError(absl::StrCat("rule must be one of ", absl::StrJoin(names, ", "),
                                                 "; got \"", name, "\""));
}

}  // namespace ccbeta::learners
