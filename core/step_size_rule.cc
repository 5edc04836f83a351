#include "core/step_size_rule.h"

#include <cstring>
#include <type_traits>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"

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

template <class R>
constexpr bool kIsParamRule = std::is_base_of_v<ParamRuleTag, R>;

// Every parameter rule, in the variant's order.
template <class... Rs>
struct ParamRuleList {};
using AllParamRules =
    ParamRuleList<HarmonicRule, PolynomialRule, McClainRule, StcRule, KestenRule, IdbdRule,
                  AutostepRule, DeltaBarDeltaRule, RmsPropRule, AdamRule, OsaRule, CcPersistRule>;

template <class... Rs>
std::vector<ParamRuleKind> KindsOf(ParamRuleList<Rs...>) {
  return {ParamRuleKind{Rs::kName, Rs::kParams}...};
}

template <class R>
absl::StatusOr<StepSizeRule> MakeNamed(const NamedParams& params) {
  typename R::Values values = R::Defaults();
  std::array<bool, std::tuple_size_v<typename R::Values>> given{};
  for (const auto& [name, value] : params) {
    size_t i = 0;
    while (i < R::kParams.size() && R::kParams[i].name != name) ++i;
    if (i == R::kParams.size()) {
      std::vector<std::string> names;
      for (const ParamSpec& spec : R::kParams) names.emplace_back(spec.name);
      return absl::InvalidArgumentError(absl::StrCat(R::kName, ": no parameter \"", name,
                                                     "\"; it has ", absl::StrJoin(names, ", ")));
    }
    if (given[i]) {
      return absl::InvalidArgumentError(
          absl::StrCat(R::kName, ": parameter ", name, " given twice"));
    }
    given[i] = true;
    values[i] = value;
  }
  absl::StatusOr<R> rule = R::Create(values);
  if (!rule.ok()) return rule.status();
  return StepSizeRule(*std::move(rule));
}

template <class... Rs>
absl::StatusOr<StepSizeRule> MakeByName(ParamRuleList<Rs...>, absl::string_view name,
                                        const NamedParams& params) {
  absl::StatusOr<StepSizeRule> result =
      absl::InvalidArgumentError(absl::StrCat("unknown step-size rule \"", name, "\""));
  (void)((name == Rs::kName ? (result = MakeNamed<Rs>(params), true) : false) || ...);
  return result;
}

}  // namespace

absl::Status CheckParams(absl::string_view rule, absl::Span<const ParamSpec> specs,
                         absl::Span<const double> values) {
  for (size_t i = 0; i < specs.size(); ++i) {
    const ParamSpec& spec = specs[i];
    const double v = values[i];
    const bool above = spec.low_open ? v > spec.low : v >= spec.low;
    const bool below = spec.high_open ? v < spec.high : v <= spec.high;
    if (!(above && below)) {  // NaN fails both
      return absl::InvalidArgumentError(absl::StrCat(
          rule, ": ", spec.name, " must be in ", spec.low_open ? "(" : "[", spec.low, ", ",
          spec.high, spec.high_open ? ")" : "]", ", got ", v));
    }
  }
  return absl::OkStatus();
}

absl::Status IdbdRule::CheckTogether(const Values& v) {
  if (v[2] > v[3]) {
    return absl::InvalidArgumentError(absl::StrCat(
        kName, ": min_beta (", v[2], ") must not exceed max_beta (", v[3], ")"));
  }
  return absl::OkStatus();
}

absl::Status CcPersistRule::CheckTogether(const Values& v) {
  if (v[4] > v[5]) {
    return absl::InvalidArgumentError(absl::StrCat(
        kName, ": min_beta (", v[4], ") must not exceed max_beta (", v[5], ")"));
  }
  return absl::OkStatus();
}

absl::Span<const ParamRuleKind> ParamRuleKinds() {
  static const std::vector<ParamRuleKind>* const kinds =
      new std::vector<ParamRuleKind>(KindsOf(AllParamRules{}));
  return *kinds;
}

absl::StatusOr<StepSizeRule> MakeParamRule(absl::string_view name, const NamedParams& params) {
  return MakeByName(AllParamRules{}, name, params);
}

NamedParams RuleParams(const StepSizeRule& rule) {
  return std::visit(
      [](const auto& r) {
        using R = std::decay_t<decltype(r)>;
        NamedParams out;
        if constexpr (kIsParamRule<R>) {
          for (size_t i = 0; i < R::kParams.size(); ++i) {
            out.emplace_back(std::string(R::kParams[i].name), r.values()[i]);
          }
        }
        return out;
      },
      rule);
}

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
          [&rule](const auto& r) {
            using R = std::decay_t<decltype(r)>;
            return absl::StrCat(R::kName, "(",
                                absl::StrJoin(RuleParams(rule), ", ",
                                              [](std::string* out, const auto& p) {
                                                absl::StrAppend(out, p.first, "=", p.second);
                                              }),
                                ")");
          },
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
          [&](const auto& r) {
            using R = std::decay_t<decltype(r)>;
            const auto& other = std::get<R>(b).values();
            for (size_t i = 0; i < other.size(); ++i) {
              if (!SameBits(r.values()[i], other[i])) return false;
            }
            return true;
          },
      },
      a);
}

}  // namespace ccbeta
