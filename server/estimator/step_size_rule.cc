#include "server/estimator/step_size_rule.h"

#include <cstring>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"

namespace ccbeta {
namespace {

// Written so that NaN fails: every comparison with NaN is false.
bool InClosedRange(double value, double low, double high) {
  return value >= low && value <= high;
}

bool SameBits(double a, double b) { return std::memcmp(&a, &b, sizeof a) == 0; }

template <class... Ts>
struct Overloaded : Ts... {
  using Ts::operator()...;
};
template <class... Ts>
Overloaded(Ts...) -> Overloaded<Ts...>;

}  // namespace

absl::StatusOr<CcBetaRule> CcBetaRule::Create(const Params& params) {
  if (!InClosedRange(params.k, 0.0, 1.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("ccbeta: k must be in [0, 1], got ", params.k));
  }
  if (!InClosedRange(params.min_beta, 0.0, 1.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("ccbeta: min_beta must be in [0, 1], got ", params.min_beta));
  }
  if (!InClosedRange(params.max_beta, 0.0, 1.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("ccbeta: max_beta must be in [0, 1], got ", params.max_beta));
  }
  if (params.min_beta > params.max_beta) {
    return absl::InvalidArgumentError(absl::StrCat(
        "ccbeta: min_beta (", params.min_beta, ") must not exceed max_beta (",
        params.max_beta, ")"));
  }
  if (params.normalisation != Normalisation::kSign &&
      params.normalisation != Normalisation::kRaw) {
    return absl::InvalidArgumentError("ccbeta: normalisation must be sign or raw");
  }
  if (params.weighting != Weighting::kCc && params.weighting != Weighting::kCc2) {
    return absl::InvalidArgumentError("ccbeta: weighting must be cc or cc2");
  }
  return CcBetaRule(params);
}

absl::StatusOr<FixedRule> FixedRule::Create(double beta) {
  if (!(beta > 0.0 && beta <= 1.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("fixed: beta must be in (0, 1], got ", beta));
  }
  return FixedRule(beta);
}

absl::string_view RuleName(const StepSizeRule& rule) {
  return std::visit([](const auto& r) { return std::decay_t<decltype(r)>::kName; }, rule);
}

std::string DescribeRule(const StepSizeRule& rule) {
  return std::visit(
      Overloaded{
          [](const CcBetaRule& r) {
            const CcBetaRule::Params& p = r.params();
            return absl::StrCat(
                CcBetaRule::kName, "(k=", p.k, ", min_beta=", p.min_beta,
                ", max_beta=", p.max_beta, ", normalisation=",
                p.normalisation == CcBetaRule::Normalisation::kSign ? "sign" : "raw",
                ", weighting=", p.weighting == CcBetaRule::Weighting::kCc ? "cc" : "cc2",
                ")");
          },
          [](const FixedRule& r) { return absl::StrCat(FixedRule::kName, "(beta=", r.beta(), ")"); },
          [](const ReducingRule&) { return absl::StrCat(ReducingRule::kName, "(beta=1/i)"); },
      },
      rule);
}

bool SameRule(const StepSizeRule& a, const StepSizeRule& b) {
  if (a.index() != b.index()) return false;
  return std::visit(
      Overloaded{
          [&](const CcBetaRule& r) {
            const CcBetaRule::Params& p = r.params();
            const CcBetaRule::Params& q = std::get<CcBetaRule>(b).params();
            return SameBits(p.k, q.k) && SameBits(p.min_beta, q.min_beta) &&
                   SameBits(p.max_beta, q.max_beta) && p.normalisation == q.normalisation &&
                   p.weighting == q.weighting;
          },
          [&](const FixedRule& r) { return SameBits(r.beta(), std::get<FixedRule>(b).beta()); },
          [](const ReducingRule&) { return true; },
      },
      a);
}

}  // namespace ccbeta
