// Step-size rules: how the step size beta_i of the delta rule
//
//   D_i = z_i - Q_{i-1}
//   Q_i = Q_{i-1} + beta_i * D_i
//
// is chosen for each update of one estimate. A rule is a small value type
// holding validated parameters, made by a `Create` factory that rejects a bad
// parameter with `InvalidArgument` naming it. Rules are immutable and
// thread-compatible; all per-entry state lives in `EntryState`.
//
// Each rule provides
//
//   double NextBeta(EntryState& entry, double error) const;
//
// called once per update, before the estimate moves, with `entry` still
// holding the state of update i-1 and `error` = D_i. It returns beta_i and may
// update `entry.cc` and `entry.rule_state`. `NextBeta` is inline so that the
// table's batch kernel, instantiated once per rule, has no virtual call in its
// inner loop.
//
// Adding a rule: write its class here (or in its own header included here),
// add it to `StepSizeRule`, and give it a `kName`. Tables, storage and the
// service dispatch on the variant and need no change.
//
// Example:
//
//   CcBetaRule::Params params;  // the paper's settings
//   params.k = 0.8;
//   absl::StatusOr<CcBetaRule> rule = CcBetaRule::Create(params);
//   if (!rule.ok()) return rule.status();
//   EntryState entry;
//   double beta = rule->NextBeta(entry, /*error=*/0.5);  // 1.0: first update

#ifndef CCBETA_CORE_STEP_SIZE_RULE_H_
#define CCBETA_CORE_STEP_SIZE_RULE_H_

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <utility>
#include <variant>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "core/entry_state.h"
#include "core/field_rules.h"

namespace ccbeta {

// ccBeta (Pendrith & Ryan 1997, equations (9)-(11) and the pseudo-code that
// follows them). With e_i = D_i (raw) or sgn(D_i) (sign):
//
//   sum_square_err_i = K * sum_square_err_{i-1} + e_i^2
//   sum_product_i    = K * sum_product_{i-1}    + e_i * e_{i-1}
//   cc_i = sum_product_i / sqrt(sum_square_err_i * sum_square_err_{i-1}),
//          or 1 when that denominator is 0 (the start of learning)
//   beta_i = cc_i * MAX_BETA (cc weighting) or cc_i^2 * MAX_BETA (cc2),
//            if cc_i > 0, else 0; then clamped to [MIN_BETA, MAX_BETA].
//
// The clamp at MAX_BETA only matters for rounding: |cc_i| <= 1 by
// Cauchy-Schwarz, but the floating-point quotient can exceed 1 by an ulp.
class CcBetaRule {
 public:
  static constexpr absl::string_view kName = "ccbeta";

  enum class Normalisation { kSign, kRaw };
  enum class Weighting { kCc, kCc2 };

  // The paper's settings are the defaults.
  struct Params {
    double k = 0.9;           // decay of both sums, in [0, 1]
    double min_beta = 0.01;   // in [0, max_beta]
    double max_beta = 1.0;    // in [min_beta, 1]
    Normalisation normalisation = Normalisation::kSign;
    Weighting weighting = Weighting::kCc;
  };

  static absl::StatusOr<CcBetaRule> Create(const Params& params);

  const Params& params() const { return params_; }

  double NextBeta(EntryState& entry, double error) const {
    const double e = params_.normalisation == Normalisation::kSign
                         ? static_cast<double>((error > 0.0) - (error < 0.0))
                         : error;
    double& sum_square_err = entry.rule_state[0];
    double& sum_product = entry.rule_state[1];
    double& previous = entry.rule_state[2];
    const double previous_sum_square_err = sum_square_err;
    sum_square_err = params_.k * sum_square_err + e * e;
    sum_product = params_.k * sum_product + e * previous;
    previous = e;
    const double denominator = sum_square_err * previous_sum_square_err;
    // Raw errors near 1e100 overflow the product (cc would be 0, not NaN);
    // the roots apart then, with the same quotient.
    const double cc = !(denominator > 0.0) ? 1.0
                      : denominator <= std::numeric_limits<double>::max()
                          ? sum_product / std::sqrt(denominator)
                          : sum_product / (std::sqrt(sum_square_err) *
                                           std::sqrt(previous_sum_square_err));
    entry.cc = cc;
    // max(cc, 0) is the pseudo-code's "if cc > 0 ... else 0" without a
    // branch: the sign of cc is as unpredictable as the noise.
    double weight = std::max(cc, 0.0);
    if (params_.weighting == Weighting::kCc2) weight *= weight;
    return std::min(std::max(weight * params_.max_beta, params_.min_beta), params_.max_beta);
  }

 private:
  explicit CcBetaRule(const Params& params) : params_(params) {}
  Params params_;
};

// A constant step size beta in (0, 1].
class FixedRule {
 public:
  static constexpr absl::string_view kName = "fixed";

  static absl::StatusOr<FixedRule> Create(double beta);

  double beta() const { return beta_; }

  double NextBeta(EntryState& /*entry*/, double /*error*/) const { return beta_; }

 private:
  explicit FixedRule(double beta) : beta_(beta) {}
  double beta_;
};

// beta_i = 1/i: the estimate is the running mean of the returns (whatever the
// initial estimate, since beta_1 = 1).
class ReducingRule {
 public:
  static constexpr absl::string_view kName = "reducing";

  static absl::StatusOr<ReducingRule> Create() { return ReducingRule(); }

  double NextBeta(EntryState& entry, double /*error*/) const {
    return 1.0 / static_cast<double>(entry.count + 1);
  }

 private:
  ReducingRule() = default;
};

// One rule of any kind. Dispatch with `std::visit` once per batch, never per
// update.
using StepSizeRule =
    std::variant<CcBetaRule, FixedRule, ReducingRule, HarmonicRule, PolynomialRule, McClainRule,
                 StcRule, KestenRule, IdbdRule, AutostepRule, DeltaBarDeltaRule, RmsPropRule,
                 AdamRule, OsaRule, CcPersistRule>;

// The rule's `kName`: "ccbeta", "fixed", "reducing", "idbd", ...
absl::string_view RuleName(const StepSizeRule& rule);

// A one-line description with every parameter, e.g.
// "ccbeta(k=0.9, min_beta=0.01, max_beta=1, normalisation=sign, weighting=cc)".
std::string DescribeRule(const StepSizeRule& rule);

// True when both rules are of the same kind with bit-identical parameters.
bool SameRule(const StepSizeRule& a, const StepSizeRule& b);

// The rules whose parameters are all `ParamSpec`s (every rule but ccbeta,
// fixed and reducing): their names, and each one's parameters.
struct ParamRuleKind {
  absl::string_view name;
  absl::Span<const ParamSpec> params;
};
absl::Span<const ParamRuleKind> ParamRuleKinds();

// A parameter rule made by name from (name, value) pairs; a parameter not
// given takes its default. InvalidArgument for an unknown rule, an unknown or
// repeated parameter, or a value out of range.
using NamedParams = std::vector<std::pair<std::string, double>>;
absl::StatusOr<StepSizeRule> MakeParamRule(absl::string_view name, const NamedParams& params);

// A parameter rule's values by name, in `kParams` order; empty for ccbeta,
// fixed and reducing.
NamedParams RuleParams(const StepSizeRule& rule);

}  // namespace ccbeta

#endif  // CCBETA_CORE_STEP_SIZE_RULE_H_
