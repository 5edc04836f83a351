#include "sim/learners/rule_names.h"

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"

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
  return absl::InvalidArgumentError(absl::StrCat(
      "rule must be ccbeta, ccbeta-cc2, ccbeta-raw, reducing or fixed-BETA, got \"", name, "\""));
}

}  // namespace ccbeta::learners
