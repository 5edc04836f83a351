// The step-size rules of the field beside ccBeta, in their scalar (tracking)
// forms: one estimate Q, updated by Q_i = Q_{i-1} + beta_i * D_i with
// D_i = z_i - Q_{i-1} (the input x of the papers' linear forms is 1).
//
// Every rule here is a `ParamRule`: its parameters are plain doubles listed
// in `kParams` (name, published default, valid range), so that the proto,
// the store, the CLI and the descriptions handle all of them with one piece
// of code. `NextBeta` follows the contract of step_size_rule.h: called once
// per update with `entry` still holding update i-1 (entry.count = i-1,
// entry.beta = beta_{i-1}), it returns beta_i in [0, 1] and keeps the rule's
// state in entry.rule_state. On the first update (count 0) every rule starts
// from its initial state, whatever rule_state holds.
//
// Defaults are the papers' published settings where the paper gives one for
// this setting; where it tunes per problem, the default is said to be ours.

#ifndef CCBETA_CORE_FIELD_RULES_H_
#define CCBETA_CORE_FIELD_RULES_H_

#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/types/span.h"
#include "core/entry_state.h"

namespace ccbeta {

// One numeric parameter of a rule. Valid values lie in [low, high], with an
// open end where `low_open`/`high_open` is set.
struct ParamSpec {
  absl::string_view name;
  double default_value;
  double low, high;
  bool low_open, high_open;
  absl::string_view doc;
};

// InvalidArgument naming the rule and the parameter when a value lies outside
// its spec (NaN included); `values` and `specs` are parallel.
absl::Status CheckParams(absl::string_view rule, absl::Span<const ParamSpec> specs,
                         absl::Span<const double> values);

// Tag base of the rules whose parameters are all described by `kParams`.
struct ParamRuleTag {};

// The parameter storage shared by every ParamRule: values in `Derived::kParams`
// order, checked by `Create`.
template <class Derived, size_t N>
class ParamRule : public ParamRuleTag {
 public:
  using Values = std::array<double, N>;

  static Values Defaults() {
    Values v{};
    for (size_t i = 0; i < N; ++i) v[i] = Derived::kParams[i].default_value;
    return v;
  }
  // Checks every value against its spec, then the rule's own cross-checks.
  static absl::StatusOr<Derived> Create(const Values& values) {
    absl::Status s = CheckParams(Derived::kName, Derived::kParams, values);
    if (s.ok()) s = Derived::CheckTogether(values);
    if (!s.ok()) return s;
    return Derived(values);
  }
  static absl::StatusOr<Derived> Create() { return Create(Defaults()); }

  const Values& values() const { return values_; }
  static absl::Status CheckTogether(const Values&) { return absl::OkStatus(); }

 protected:
  explicit ParamRule(const Values& values) : values_(values) {}
  Values values_;
};

// The sign of x as -1, 0 or 1.
inline double Sign(double x) { return static_cast<double>((x > 0.0) - (x < 0.0)); }

// ---------------------------------------------------------------------------
// Deterministic schedules: beta_i depends on i alone (McClain: on beta_{i-1}).

// Generalised harmonic: beta_i = a / (a + i - 1). a = 1 is 1/i.
class HarmonicRule : public ParamRule<HarmonicRule, 1> {
 public:
  static constexpr absl::string_view kName = "harmonic";
  static constexpr std::array<ParamSpec, 1> kParams = {{
      {"a", 10.0, 0.0, 1e12, true, false, "beta_i = a / (a + i - 1)"},
  }};
  double NextBeta(EntryState& entry, double /*error*/) const {
    const double a = values_[0];
    return a / (a + static_cast<double>(entry.count));
  }

 private:
  friend class ParamRule<HarmonicRule, 1>;
  using ParamRule::ParamRule;
};

// Polynomial: beta_i = 1 / i^p; p in (0.5, 1] meets the Robbins-Monro
// conditions, smaller p tracks better.
class PolynomialRule : public ParamRule<PolynomialRule, 1> {
 public:
  static constexpr absl::string_view kName = "polynomial";
  static constexpr std::array<ParamSpec, 1> kParams = {{
      {"p", 0.7, 0.0, 1.0, true, false, "beta_i = 1 / i^p"},
  }};
  double NextBeta(EntryState& entry, double /*error*/) const {
    return std::pow(static_cast<double>(entry.count + 1), -values_[0]);
  }

 private:
  friend class ParamRule<PolynomialRule, 1>;
  using ParamRule::ParamRule;
};

// McClain (1974): beta_1 = 1, beta_i = beta_{i-1} / (1 + beta_{i-1} - target):
// 1/i at first, then settling at `target` (target 0 is 1/i throughout).
class McClainRule : public ParamRule<McClainRule, 1> {
 public:
  static constexpr absl::string_view kName = "mcclain";
  static constexpr std::array<ParamSpec, 1> kParams = {{
      {"target", 0.05, 0.0, 1.0, false, false, "the step size the schedule settles at"},
  }};
  double NextBeta(EntryState& entry, double /*error*/) const {
    if (entry.count == 0) return 1.0;
    const double previous = entry.beta;
    // 0/0 only for a previous step of 0 with target 1, where the schedule
    // stays at its target.
    const double denominator = 1.0 + previous - values_[0];
    return denominator > 0.0 ? std::clamp(previous / denominator, 0.0, 1.0) : values_[0];
  }

 private:
  friend class ParamRule<McClainRule, 1>;
  using ParamRule::ParamRule;
};

// Search-then-converge (Darken & Moody 1992), with t = i - 1:
//   beta_i = b0 (1 + (c/b0)(t/tau)) / (1 + (c/b0)(t/tau) + t^2/tau):
// about b0 while t << tau ("search"), about c/t after ("converge").
class StcRule : public ParamRule<StcRule, 3> {
 public:
  static constexpr absl::string_view kName = "stc";
  static constexpr std::array<ParamSpec, 3> kParams = {{
      {"initial_beta", 1.0, 0.0, 1.0, true, false, "b0, the step size while searching"},
      {"c", 1.0, 0.0, 1e12, true, false, "the step size tends to c/t"},
      {"tau", 100.0, 0.0, 1e12, true, false, "how many updates the search lasts"},
  }};
  double NextBeta(EntryState& entry, double /*error*/) const {
    const double b0 = values_[0], c = values_[1], tau = values_[2];
    if (entry.count == 0) return b0;
    // The same ratio multiplied through by tau: t^2 / (tau + (c/b0) t)
    // stays finite for any tau > 0, where t / tau and t^2 / tau overflow
    // to inf / inf for a tiny tau.
    const double t = static_cast<double>(entry.count);
    return std::min(b0 / (1.0 + t * t / (tau + (c / b0) * t)), 1.0);
  }

 private:
  friend class ParamRule<StcRule, 3>;
  using ParamRule::ParamRule;
};

// Kesten (1958): beta_i = a / (a + K_i - 1), where K_i = i for i <= 2 and
// afterwards grows by one at each sign change of successive errors, so the
// step shrinks only while the errors alternate. rule_state: [0] K_i,
// [1] D_i.
class KestenRule : public ParamRule<KestenRule, 1> {
 public:
  static constexpr absl::string_view kName = "kesten";
  static constexpr std::array<ParamSpec, 1> kParams = {{
      {"a", 1.0, 0.0, 1e12, true, false, "beta_i = a / (a + K_i - 1)"},
  }};
  double NextBeta(EntryState& entry, double error) const {
    double& k = entry.rule_state[0];
    double& previous = entry.rule_state[1];
    if (entry.count < 2) {
      k = static_cast<double>(entry.count + 1);
    } else if (error * previous < 0.0) {
      k += 1.0;
    }
    previous = error;
    const double a = values_[0];
    // (a + k) - 1 loses a tiny a to rounding (a / 0 = inf); k - 1 is exact.
    return a / (a + (k - 1.0));
  }

 private:
  friend class ParamRule<KestenRule, 1>;
  using ParamRule::ParamRule;
};

// ---------------------------------------------------------------------------
// Meta-learned step sizes.

// IDBD (Sutton 1992), x = 1:
//   b <- b + theta * D * h;  beta = exp(b), clamped to [min_beta, max_beta]
//   (b with it, so it cannot run away);  Q <- Q + beta * D;
//   h <- h * max(0, 1 - beta) + beta * D.
// rule_state: [0] b = log beta, [1] h. Sutton tunes theta per problem; 0.01
// and the initial step 0.05 are ours.
class IdbdRule : public ParamRule<IdbdRule, 4> {
 public:
  static constexpr absl::string_view kName = "idbd";
  static constexpr std::array<ParamSpec, 4> kParams = {{
      {"theta", 0.01, 0.0, 1e6, false, false, "the meta step size"},
      {"initial_beta", 0.05, 0.0, 1.0, true, false, "beta before any update"},
      {"min_beta", 1e-6, 0.0, 1.0, true, false, "smallest step size"},
      {"max_beta", 1.0, 0.0, 1.0, true, false, "largest step size"},
  }};
  static absl::Status CheckTogether(const Values& v);

  double NextBeta(EntryState& entry, double error) const {
    double& log_beta = entry.rule_state[0];
    double& h = entry.rule_state[1];
    if (entry.count == 0) {
      log_beta = std::log(values_[1]);
      h = 0.0;
    }
    log_beta = std::clamp(log_beta + values_[0] * error * h, log_min_, log_max_);
    const double beta = std::clamp(std::exp(log_beta), values_[2], values_[3]);
    h = h * std::max(0.0, 1.0 - beta) + beta * error;
    return beta;
  }

 private:
  friend class ParamRule<IdbdRule, 4>;
  explicit IdbdRule(const Values& v)
      : ParamRule(v), log_min_(std::log(v[2])), log_max_(std::log(v[3])) {}
  double log_min_, log_max_;
};

// Autostep (Mahmood, Sutton, Degris & Pilarski 2012), x = 1:
//   v <- max(|D h|, v + beta (|D h| - v) / tau)
//   beta <- beta * exp(mu * D h / v)  (if v > 0);  beta <- min(beta, 1)
//   Q <- Q + beta * D;  h <- h (1 - beta) + beta * D.
// rule_state: [0] beta, [1] h, [2] v. mu and tau are the paper's; the paper
// sets the initial step per problem, 0.1 is ours.
class AutostepRule : public ParamRule<AutostepRule, 3> {
 public:
  static constexpr absl::string_view kName = "autostep";
  static constexpr std::array<ParamSpec, 3> kParams = {{
      {"mu", 0.01, 0.0, 1e6, false, false, "the meta step size"},
      {"tau", 1e4, 0.0, 1e12, true, false, "time scale of the normaliser v"},
      {"initial_beta", 0.1, 0.0, 1.0, true, false, "beta before any update"},
  }};
  double NextBeta(EntryState& entry, double error) const {
    double& beta = entry.rule_state[0];
    double& h = entry.rule_state[1];
    double& v = entry.rule_state[2];
    if (entry.count == 0) {
      beta = values_[2];
      h = 0.0;
      v = 0.0;
    }
    const double dh = error * h;
    // v moves towards |D h| and never past it, nor past where it was: for
    // tau < 1 the step beta / tau would overshoot (to inf for a tiny tau).
    const double v_before = v;
    v = std::max(std::fabs(dh), v + beta * (std::fabs(dh) - v) / values_[1]);
    v = std::min(v, std::max(std::fabs(dh), v_before));
    // |D h / v| <= 1, so the exponent is at most mu; beyond +-700 exp
    // overflows (and 0 * inf is NaN), and beta is at 1 or 0 long before.
    if (v > 0.0) beta *= std::exp(std::clamp(values_[0] * dh / v, -700.0, 700.0));
    beta = std::min(beta, 1.0);
    h = h * (1.0 - beta) + beta * error;
    return beta;
  }

 private:
  friend class ParamRule<AutostepRule, 3>;
  using ParamRule::ParamRule;
};

// Delta-bar-delta (Jacobs 1988), on the gradient -D of D^2/2:
//   beta += kappa  if bar_{i-1} * D_i > 0;  beta *= 1 - phi  if < 0
//   (clamped to [0, max_beta]);  bar_i = (1 - theta) D_i + theta bar_{i-1}.
// rule_state: [0] beta, [1] bar. kappa, phi and theta are Jacobs's settings
// for his XOR runs; the initial step 0.05 is ours.
class DeltaBarDeltaRule : public ParamRule<DeltaBarDeltaRule, 5> {
 public:
  static constexpr absl::string_view kName = "delta_bar_delta";
  static constexpr std::array<ParamSpec, 5> kParams = {{
      {"initial_beta", 0.05, 0.0, 1.0, true, false, "beta before any update"},
      {"kappa", 0.035, 0.0, 1.0, false, false, "additive increase while errors agree"},
      {"phi", 0.333, 0.0, 1.0, false, false, "fraction lost when they disagree"},
      {"theta", 0.7, 0.0, 1.0, false, true, "smoothing of the error trace"},
      {"max_beta", 1.0, 0.0, 1.0, true, false, "largest step size"},
  }};
  double NextBeta(EntryState& entry, double error) const {
    double& beta = entry.rule_state[0];
    double& bar = entry.rule_state[1];
    if (entry.count == 0) {
      beta = values_[0];
      bar = 0.0;
    }
    const double agreement = bar * error;
    if (agreement > 0.0) {
      beta = std::min(beta + values_[1], values_[4]);
    } else if (agreement < 0.0) {
      beta *= 1.0 - values_[2];
    }
    bar = (1.0 - values_[3]) * error + values_[3] * bar;
    return beta;
  }

 private:
  friend class ParamRule<DeltaBarDeltaRule, 5>;
  using ParamRule::ParamRule;
};

// RMSProp (Tieleman & Hinton 2012) for one estimate: the step eta * D / rms,
// as a step size beta = min(1, eta / (sqrt(v) + epsilon)), with
// v = rho v + (1 - rho) D^2. eta is in the units of the returns.
// rule_state: [0] v. Defaults: the lecture's rho, the common eta and epsilon.
class RmsPropRule : public ParamRule<RmsPropRule, 3> {
 public:
  static constexpr absl::string_view kName = "rmsprop";
  static constexpr std::array<ParamSpec, 3> kParams = {{
      {"eta", 0.001, 0.0, 1e100, true, false, "the normalised step, in units of the returns"},
      {"rho", 0.9, 0.0, 1.0, false, true, "decay of the mean square error"},
      {"epsilon", 1e-8, 0.0, 1e100, true, false, "added to the root mean square"},
  }};
  double NextBeta(EntryState& entry, double error) const {
    double& v = entry.rule_state[0];
    if (entry.count == 0) v = 0.0;
    v = values_[1] * v + (1.0 - values_[1]) * error * error;
    return std::min(1.0, values_[0] / (std::sqrt(v) + values_[2]));
  }

 private:
  friend class ParamRule<RmsPropRule, 3>;
  using ParamRule::ParamRule;
};

// Adam (Kingma & Ba 2015) for one estimate, t = i:
//   m = b1 m + (1 - b1) D;  v = b2 v + (1 - b2) D^2
//   step = eta * (m / (1 - b1^t)) / (sqrt(v / (1 - b2^t)) + epsilon)
// as a step size beta = step / D, clipped to [0, 1]: a table keeps step
// sizes, so a momentum step against the current error becomes 0 and one
// past the return stops at it. rule_state: [0] m, [1] v. The paper's
// defaults.
class AdamRule : public ParamRule<AdamRule, 4> {
 public:
  static constexpr absl::string_view kName = "adam";
  static constexpr std::array<ParamSpec, 4> kParams = {{
      {"eta", 0.001, 0.0, 1e100, true, false, "the step, in units of the returns"},
      {"beta1", 0.9, 0.0, 1.0, false, true, "decay of the mean error"},
      {"beta2", 0.999, 0.0, 1.0, false, true, "decay of the mean square error"},
      {"epsilon", 1e-8, 0.0, 1e100, true, false, "added to the root mean square"},
  }};
  double NextBeta(EntryState& entry, double error) const {
    double& m = entry.rule_state[0];
    double& v = entry.rule_state[1];
    if (entry.count == 0) m = v = 0.0;
    const double b1 = values_[1], b2 = values_[2];
    m = b1 * m + (1.0 - b1) * error;
    v = b2 * v + (1.0 - b2) * error * error;
    if (error == 0.0) return 0.0;
    const double t = static_cast<double>(entry.count + 1);
    // b^t as exp(t log b): a third of the cost of std::pow here.
    const double m_hat = m / (1.0 - std::exp(t * log_b1_));
    const double v_hat = v / (1.0 - std::exp(t * log_b2_));
    const double step = values_[0] * m_hat / (std::sqrt(v_hat) + values_[3]);
    return std::clamp(step / error, 0.0, 1.0);
  }

 private:
  friend class ParamRule<AdamRule, 4>;
  explicit AdamRule(const Values& v)
      : ParamRule(v), log_b1_(std::log(v[1])), log_b2_(std::log(v[2])) {}
  double log_b1_, log_b2_;  // log(0) = -inf gives exp = 0: b^t for b = 0
};

// ---------------------------------------------------------------------------
// Rules that estimate the bias of the estimate.

// The optimal stepsize algorithm (OSA) of George & Powell (2006), their
// bias-adjusted Kalman filter, for the j-th error D (j = i - 1, from the
// second update on; beta_1 = 1, lambda_1 = 1):
//   nu_j = nu_{j-1} / (1 + nu_{j-1} - nu)    (McClain, nu_1 = 1)
//   bias_j  = (1 - nu_j) bias_{j-1}  + nu_j D
//   delta_j = (1 - nu_j) delta_{j-1} + nu_j D^2
//   sigma2  = (delta_j - bias_j^2) / (1 + lambda_{i-1})
//   beta_i  = 1 - sigma2 / delta_j           (lambda/(1+lambda) if delta_j = 0)
//   lambda_i = (1 - beta_i)^2 lambda_{i-1} + beta_i^2
// rule_state: [0] bias, [1] delta, [2] lambda. nu = 0.05 is ours (the paper
// studies a range).
class OsaRule : public ParamRule<OsaRule, 1> {
 public:
  static constexpr absl::string_view kName = "osa";
  static constexpr std::array<ParamSpec, 1> kParams = {{
      {"nu", 0.05, 0.0, 1.0, true, false, "target of the McClain smoothing step"},
  }};
  double NextBeta(EntryState& entry, double error) const;

 private:
  friend class ParamRule<OsaRule, 1>;
  explicit OsaRule(const Values& v) : ParamRule(v), log_keep_(std::log1p(-v[0])) {}
  double log_keep_;  // log(1 - nu)
};

// ccPersist (this project; docs/RULES.md): the running mean while the errors
// look like noise, and a step that grows with the part of the error that
// persists. Two exponentially weighted means of the error D, a slow one
// (nu_slow) and a fast one (nu_fast), and the slow mean of D^2, each over
// the j-th error (j = i - 1) with rate max(nu, 1/j). Under pure noise a mean
// with rate nu has variance V s2, V = max(nu/(2-nu), 1/j); so
//   s2 = (delta - bias_slow^2) / (1 + lambda)         (noise variance)
//   P  = max(bias_slow^2 - c_slow V_slow s2, bias_fast^2 - c_fast V_fast s2, 0)
// is the squared mean error beyond c standard errors of noise: zero under
// noise but for rare excursions, and about the squared bias under drift or
// after a jump. Then, with lambda = beta_{i-1},
//   beta_i = lambda / (1 + lambda) + P / ((1 + lambda) delta)
// (clamped to [min_beta, max_beta]): beta_{i-1}/(1+beta_{i-1}) is exactly
// 1/i from beta = 1, the running mean; the second term is George & Powell's
// bias term with only the persistent part of the bias. P counts from the
// second error on. cc is set to the second term. rule_state: [0] the slow
// mean error, [1] the slow mean square error, [2] the fast mean error.
class CcPersistRule : public ParamRule<CcPersistRule, 6> {
 public:
  static constexpr absl::string_view kName = "ccpersist";
  static constexpr std::array<ParamSpec, 6> kParams = {{
      {"nu_slow", 0.03, 0.0, 1.0, true, false, "rate of the slow mean error (drifts)"},
      {"nu_fast", 0.25, 0.0, 1.0, true, false, "rate of the fast mean error (jumps)"},
      {"c_slow", 9.0, 0.0, 1e6, false, false, "squared standard errors the slow mean must exceed"},
      {"c_fast", 16.0, 0.0, 1e6, false, false, "squared standard errors the fast mean must exceed"},
      {"min_beta", 0.0, 0.0, 1.0, false, false, "smallest step size"},
      {"max_beta", 1.0, 0.0, 1.0, true, false, "largest step size"},
  }};
  static absl::Status CheckTogether(const Values& v);
  double NextBeta(EntryState& entry, double error) const;

 private:
  friend class ParamRule<CcPersistRule, 6>;
  using ParamRule::ParamRule;
};

// ---------------------------------------------------------------------------
// Out of line so that the header stays readable; still inline for the kernel.

inline double OsaRule::NextBeta(EntryState& entry, double error) const {
  double& bias = entry.rule_state[0];
  double& delta = entry.rule_state[1];
  double& lambda = entry.rule_state[2];
  if (entry.count == 0) {
    bias = delta = 0.0;
    lambda = 1.0;
    return 1.0;
  }
  // 1/nu_j = (1-nu)^(j-1) + (1 - (1-nu)^(j-1)) / nu, from the recursion.
  // (j = 1 apart: for nu = 1, 0 * log(0) would be NaN.)
  const double keep =
      entry.count == 1 ? 1.0 : std::exp(static_cast<double>(entry.count - 1) * log_keep_);
  const double target = values_[0];
  const double nu_j = 1.0 / (keep + (1.0 - keep) / target);
  bias = (1.0 - nu_j) * bias + nu_j * error;
  delta = (1.0 - nu_j) * delta + nu_j * error * error;
  double beta;
  if (delta > 0.0) {
    const double sigma2 = std::max(delta - bias * bias, 0.0) / (1.0 + lambda);
    beta = std::clamp(1.0 - sigma2 / delta, 0.0, 1.0);
  } else {
    beta = lambda / (1.0 + lambda);
  }
  lambda = (1.0 - beta) * (1.0 - beta) * lambda + beta * beta;
  return beta;
}

inline double CcPersistRule::NextBeta(EntryState& entry, double error) const {
  double& slow = entry.rule_state[0];
  double& square = entry.rule_state[1];
  double& fast = entry.rule_state[2];
  const double min_beta = values_[4], max_beta = values_[5];
  if (entry.count == 0) {
    slow = square = fast = 0.0;
    entry.cc = 0.0;
    return max_beta;
  }
  const double j = static_cast<double>(entry.count);
  const double nu_slow = std::max(values_[0], 1.0 / j);
  const double nu_fast = std::max(values_[1], 1.0 / j);
  slow = (1.0 - nu_slow) * slow + nu_slow * error;
  fast = (1.0 - nu_fast) * fast + nu_fast * error;
  square = (1.0 - nu_slow) * square + nu_slow * error * error;
  const double lambda = entry.beta;
  double persistent_term = 0.0;
  if (entry.count >= 2 && square > 0.0) {
    const double s2 = std::max(square - slow * slow, 0.0) / (1.0 + lambda);
    const double v_slow = std::max(values_[0] / (2.0 - values_[0]), 1.0 / j);
    const double v_fast = std::max(values_[1] / (2.0 - values_[1]), 1.0 / j);
    const double persistent = std::max({slow * slow - values_[2] * v_slow * s2,
                                        fast * fast - values_[3] * v_fast * s2, 0.0});
    persistent_term = persistent / ((1.0 + lambda) * square);
  }
  entry.cc = persistent_term;
  return std::clamp(lambda / (1.0 + lambda) + persistent_term, min_beta, max_beta);
}

}  // namespace ccbeta

#endif  // CCBETA_CORE_FIELD_RULES_H_
