// The rules of the field (field_rules.h) against steps worked out by hand
// from each paper's equations, with x = 1. Each expected value is derived in
// the comment beside it from literal numbers, not from the code under test.

#include "core/field_rules.h"

#include <cmath>
#include <limits>
#include <vector>

#include "core/estimator_table.h"
#include "core/step_size_rule.h"
#include "gtest/gtest.h"
#include "tests/core/feed.h"

namespace ccbeta {
namespace {

constexpr double kTol = 1e-12;

using testing::Feed;
using testing::Trace;

template <class R>
StepSizeRule Make(const typename R::Values& values) {
  absl::StatusOr<R> rule = R::Create(values);
  EXPECT_TRUE(rule.ok()) << rule.status();
  return *rule;
}
template <class R>
StepSizeRule Default() {
  return Make<R>(R::Defaults());
}

TEST(HarmonicRuleTest, ByHand) {
  // a = 10: beta_i = 10 / (9 + i): 1, 10/11, 10/12.
  Trace t = Feed(Default<HarmonicRule>(), {1, 1, 1});
  EXPECT_EQ(t.betas[0], 1.0);
  EXPECT_NEAR(t.betas[1], 10.0 / 11.0, kTol);
  EXPECT_NEAR(t.betas[2], 10.0 / 12.0, kTol);
  // a = 1 is the running mean: z = 2, 4 gives 2, then 3.
  t = Feed(Make<HarmonicRule>({1.0}), {2, 4});
  EXPECT_NEAR(t.estimates[1], 3.0, kTol);
}

TEST(PolynomialRuleTest, ByHand) {
  // p = 0.7: beta_i = i^-0.7: 1, 2^-0.7 = 0.615572206..., 3^-0.7.
  Trace t = Feed(Default<PolynomialRule>(), {1, 1, 1});
  EXPECT_EQ(t.betas[0], 1.0);
  EXPECT_NEAR(t.betas[1], 0.6155722066724582, kTol);
  EXPECT_NEAR(t.betas[2], 0.4634630567719698, kTol);
}

TEST(McClainRuleTest, ByHandAndSettlesAtTarget) {
  // target 0.05: beta_1 = 1; beta_2 = 1 / (1 + 1 - 0.05) = 1/1.95;
  // beta_3 = b2 / (1 + b2 - 0.05).
  Trace t = Feed(Default<McClainRule>(), std::vector<double>(2000, 1.0));
  EXPECT_EQ(t.betas[0], 1.0);
  const double b2 = 1.0 / 1.95;
  EXPECT_NEAR(t.betas[1], b2, kTol);
  EXPECT_NEAR(t.betas[2], b2 / (1.0 + b2 - 0.05), kTol);
  EXPECT_NEAR(t.betas.back(), 0.05, 1e-9);
}

TEST(StcRuleTest, ByHandSearchThenConverge) {
  // b0 = 1, c = 1, tau = 100; t = i - 1; u = t/100.
  // i=1: t=0: 1. i=2: t=1: (1 + 0.01) / (1 + 0.01 + 1/100) = 1.01/1.02.
  Trace t = Feed(Default<StcRule>(), std::vector<double>(100001, 1.0));
  EXPECT_EQ(t.betas[0], 1.0);
  EXPECT_NEAR(t.betas[1], 1.01 / 1.02, kTol);
  // t = 100000: (1 + 1000) / (1 + 1000 + 1e8) ~ c / t.
  EXPECT_NEAR(t.betas.back(), 1001.0 / (1001.0 + 1e8), kTol);
}

TEST(KestenRuleTest, StepShrinksOnlyAtSignChanges) {
  // a = 1. z = 1, 2, 3, 0, 5 from Q = 0:
  // i=1: K=1, beta=1, Q=1.  i=2: K=2, beta=1/2, D=1, Q=1.5.
  // i=3: D=1.5, same sign as 1: K=2, beta=1/2, Q=2.25.
  // i=4: D=-2.25, sign change: K=3, beta=1/3, Q=1.5.
  // i=5: D=3.5, sign change: K=4, beta=1/4.
  Trace t = Feed(Default<KestenRule>(), {1, 2, 3, 0, 5});
  EXPECT_EQ(t.betas[0], 1.0);
  EXPECT_EQ(t.betas[1], 0.5);
  EXPECT_EQ(t.betas[2], 0.5);
  EXPECT_NEAR(t.betas[3], 1.0 / 3.0, kTol);
  EXPECT_NEAR(t.estimates[3], 1.5, kTol);
  EXPECT_EQ(t.betas[4], 0.25);
  EXPECT_EQ(t.last.rule_state[0], 4.0);
}

TEST(IdbdRuleTest, ByHand) {
  // theta = 0.01, beta_0 = 0.05. z = 1, 1:
  // i=1: h=0, b = ln 0.05, beta = 0.05, h = 0 + 0.05*1 = 0.05, Q = 0.05.
  // i=2: D = 0.95, b = ln 0.05 + 0.01*0.95*0.05, beta = 0.05 e^0.000475,
  //      h = 0.05 (1 - beta) + beta * 0.95.
  Trace t = Feed(Default<IdbdRule>(), {1, 1});
  EXPECT_NEAR(t.betas[0], 0.05, kTol);
  EXPECT_NEAR(t.estimates[0], 0.05, kTol);
  const double b2 = 0.05 * std::exp(0.000475);
  EXPECT_NEAR(t.betas[1], b2, kTol);
  EXPECT_NEAR(t.last.rule_state[1], 0.05 * (1 - b2) + b2 * 0.95, kTol);
}

TEST(IdbdRuleTest, ClampsTheStepAndItsLog) {
  // theta = 100, beta in [0.01, 0.5]: the meta step drives beta to 0.5 and
  // no further, and the stored log stays ln 0.5 (no runaway).
  Trace t = Feed(Make<IdbdRule>({100.0, 0.05, 0.01, 0.5}), std::vector<double>(50, 1.0));
  EXPECT_EQ(t.betas.back(), 0.5);
  EXPECT_NEAR(t.last.rule_state[0], std::log(0.5), kTol);
}

TEST(AutostepRuleTest, ByHand) {
  // mu = 0.01, tau = 1e4, beta_0 = 0.1. z = 1, 1:
  // i=1: h = 0, dh = 0, v = max(0, 0 + 0.1 (0 - 0)/1e4) = 0: beta stays 0.1;
  //      h = 0 + 0.1 = 0.1; Q = 0.1.
  // i=2: D = 0.9, dh = 0.09, v = max(0.09, 0 + 0.1 * 0.09 / 1e4) = 0.09,
  //      beta = 0.1 e^(0.01 * 0.09 / 0.09) = 0.1 e^0.01,
  //      h = 0.1 (1 - beta) + beta * 0.9.
  Trace t = Feed(Default<AutostepRule>(), {1, 1});
  EXPECT_NEAR(t.betas[0], 0.1, kTol);
  const double b2 = 0.1 * std::exp(0.01);
  EXPECT_NEAR(t.betas[1], b2, kTol);
  EXPECT_NEAR(t.last.rule_state[1], 0.1 * (1 - b2) + b2 * 0.9, kTol);
  EXPECT_NEAR(t.last.rule_state[2], 0.09, kTol);
}

TEST(AutostepRuleTest, StepNeverExceedsOne) {
  Trace t = Feed(Make<AutostepRule>({1e3, 1e4, 0.9}), std::vector<double>(100, 1.0));
  for (double b : t.betas) EXPECT_LE(b, 1.0);
  EXPECT_EQ(t.betas.back(), 1.0);
}

TEST(DeltaBarDeltaRuleTest, ByHand) {
  // beta_0 = 0.05, kappa = 0.035, phi = 0.333, theta = 0.7. z = 1, 1, -5:
  // i=1: bar = 0: no change, beta = 0.05, bar = 0.3 * 1 = 0.3, Q = 0.05.
  // i=2: D = 0.95, bar*D > 0: beta = 0.085, bar = 0.3*0.95 + 0.7*0.3 = 0.495,
  //      Q = 0.05 + 0.085 * 0.95 = 0.13075.
  // i=3: D = -5.13075 < 0: beta = 0.085 * 0.667.
  Trace t = Feed(Default<DeltaBarDeltaRule>(), {1, 1, -5});
  EXPECT_NEAR(t.betas[0], 0.05, kTol);
  EXPECT_NEAR(t.betas[1], 0.085, kTol);
  EXPECT_NEAR(t.estimates[1], 0.13075, kTol);
  EXPECT_NEAR(t.betas[2], 0.085 * 0.667, kTol);
  EXPECT_NEAR(t.last.rule_state[1], 0.3 * -5.13075 + 0.7 * 0.495, kTol);
}

TEST(RmsPropRuleTest, ByHand) {
  // eta = 0.001, rho = 0.9, eps = 1e-8. z = 2, 2:
  // i=1: v = 0.1 * 4 = 0.4, beta = 0.001 / (sqrt(0.4) + 1e-8), Q = 2 beta.
  Trace t = Feed(Default<RmsPropRule>(), {2, 2});
  const double b1 = 0.001 / (std::sqrt(0.4) + 1e-8);
  EXPECT_NEAR(t.betas[0], b1, kTol);
  const double d2 = 2 - 2 * b1;
  EXPECT_NEAR(t.betas[1], 0.001 / (std::sqrt(0.9 * 0.4 + 0.1 * d2 * d2) + 1e-8), kTol);
  // A huge eta is capped at beta = 1.
  EXPECT_EQ(Feed(Make<RmsPropRule>({1e6, 0.9, 1e-8}), {2}).betas[0], 1.0);
}

TEST(AdamRuleTest, ByHandAndClipped) {
  // eta = 0.001, b1 = 0.9, b2 = 0.999. z = 1 from Q = 0:
  // m = 0.1, v = 0.001; m_hat = 0.1/0.1 = 1, v_hat = 0.001/0.001 = 1;
  // step = 0.001 * 1 / (1 + 1e-8); beta = step / 1.
  Trace t = Feed(Default<AdamRule>(), {1});
  EXPECT_NEAR(t.betas[0], 0.001 / (1 + 1e-8), kTol);
  // Momentum against the error: z = 1 then -1 with a large eta. i=1: beta 1
  // (clipped), Q = 1. i=2: D = -2, m = 0.09 - 0.2 = -0.11 < 0 points the same
  // way as D: beta = eta m_hat / (sqrt(v_hat) + eps) / D, clipped to 1.
  t = Feed(Make<AdamRule>({10.0, 0.9, 0.999, 1e-8}), {1, -1});
  EXPECT_EQ(t.betas[0], 1.0);
  EXPECT_EQ(t.betas[1], 1.0);
  // eta = 0.5, z = 1, 1, 0.9: i=1: beta 0.5, Q = 0.5. i=2: D = 0.5,
  // m = 0.14, m_hat = 0.14/0.19, v_hat = 0.001249/0.001999, step about 0.466,
  // Q about 0.966. i=3: D about -0.066 but m = 0.9*0.14 + 0.1*D > 0: the
  // momentum step points away from the return, so beta is clipped to 0.
  t = Feed(Make<AdamRule>({0.5, 0.9, 0.999, 1e-8}), {1, 1, 0.9});
  EXPECT_NEAR(t.betas[0], 0.5 / (1 + 1e-8), kTol);
  EXPECT_GT(t.estimates[1], 0.9);
  EXPECT_EQ(t.betas[2], 0.0);
  EXPECT_EQ(t.estimates[2], t.estimates[1]);
  // A zero error takes no step.
  t = Feed(Default<AdamRule>(), {0.0});
  EXPECT_EQ(t.betas[0], 0.0);
}

TEST(OsaRuleTest, ByHand) {
  // nu = 0.05. z = 1, 3, 2 from Q = 0:
  // i=1: beta = 1, lambda = 1, Q = 1.
  // i=2 (j=1): nu_1 = 1: bias = D = 2, delta = 4; sigma2 = (4 - 4)/2 = 0;
  //      beta = 1 - 0 = 1; lambda = 0 + 1 = 1; Q = 3.
  // i=3 (j=2): nu_2 = 1 / ((1-0.05) + 0.05/0.05) = 1/1.95; D = -1:
  //      bias = (1 - n) 2 - n, delta = (1 - n) 4 + n,
  //      sigma2 = (delta - bias^2) / 2, beta = 1 - sigma2/delta.
  Trace t = Feed(Default<OsaRule>(), {1, 3, 2});
  EXPECT_EQ(t.betas[0], 1.0);
  EXPECT_EQ(t.betas[1], 1.0);
  const double n = 1.0 / 1.95;
  const double bias = (1 - n) * 2 - n, delta = (1 - n) * 4 + n;
  const double beta3 = 1 - ((delta - bias * bias) / 2) / delta;
  EXPECT_NEAR(t.betas[2], beta3, kTol);
  EXPECT_NEAR(t.last.rule_state[2], (1 - beta3) * (1 - beta3) + beta3 * beta3, kTol);
}

TEST(OsaRuleTest, PureNoiseFreeConstantGivesRunningMeanSteps) {
  // Returns equal to the estimate after the first: every D is 0, delta stays
  // 0 and beta_i = lambda/(1 + lambda) with lambda_1 = 1: 1/2, then
  // lambda_2 = 1/4 + 1/4 = 1/2, beta_3 = 1/3: the running mean's steps.
  Trace t = Feed(Default<OsaRule>(), {1, 1, 1});
  EXPECT_EQ(t.betas[1], 0.5);
  EXPECT_NEAR(t.betas[2], 1.0 / 3.0, kTol);
}

TEST(CcPersistRuleTest, ErrorsOfPureNoiseGiveTheRunningMean) {
  // Alternating errors of equal size have no persistent part: z = 1, -1, 1,
  // -1 ... From Q = 0: i=1 beta = 1, Q = 1. Then beta_i = b/(1+b) = 1/i as
  // long as P = 0. i=2 (j=1): too early for P: 1/2, Q = 0.
  // i=3 (j=2): D = 1; slow = fast = mean(-2, 1) = -0.5 (rates 1/2),
  // square = (4 + 1)/2 = 2.5, lambda = 1/2, s2 = (2.5 - 0.25)/1.5 = 1.5,
  // V = 1/2: slow^2 - 9 * 0.5 * 1.5 < 0 and 0.25 - 16 * 0.5 * 1.5 < 0: P = 0,
  // beta = (1/2)/(3/2) = 1/3.
  Trace t = Feed(Default<CcPersistRule>(), {1, -1, 1});
  EXPECT_EQ(t.betas[0], 1.0);
  EXPECT_EQ(t.betas[1], 0.5);
  EXPECT_NEAR(t.betas[2], 1.0 / 3.0, kTol);
  EXPECT_EQ(t.ccs[2], 0.0);
}

TEST(CcPersistRuleTest, PersistentErrorRaisesTheStep) {
  // Hold z = 0 for 200 updates, then z = 1: the running mean would take a
  // step of 1/201; the fast mean sees the jump at once.
  std::vector<double> z(200, 0.0);
  z.push_back(1.0);
  z.push_back(1.0);
  Trace t = Feed(Default<CcPersistRule>(), z);
  EXPECT_NEAR(t.betas[199], 1.0 / 200.0, 1e-12);
  // i=201 (j=200): square = 0 before, so square = 0.03 (rate 0.03), fast =
  // 0.25, slow = 0.03; lambda = 1/200; s2 = (0.03 - 0.0009)/(1 + 1/200);
  // fast^2 - 16 * (0.25/1.75) * s2 = 0.0625 - 0.0662 < 0;
  // slow^2 - 9 * (0.03/1.97) * s2 = 0.0009 - 0.00398 < 0: P = 0 still.
  EXPECT_NEAR(t.betas[200], (1.0 / 200) / (1 + 1.0 / 200), 1e-12);
  // i=202: D = 1 - 1/201; the fast mean now clears its threshold and the
  // step jumps far above the running mean's 1/202.
  EXPECT_GT(t.betas[201], 0.2);
  EXPECT_GT(t.ccs[201], 0.0);
}

TEST(ParamRulesTest, DefaultsAreValidAndDescribed) {
  for (const ParamRuleKind& kind : ParamRuleKinds()) {
    absl::StatusOr<StepSizeRule> rule = MakeParamRule(kind.name, {});
    ASSERT_TRUE(rule.ok()) << kind.name << ": " << rule.status();
    EXPECT_EQ(RuleName(*rule), kind.name);
    EXPECT_EQ(RuleParams(*rule).size(), kind.params.size());
    EXPECT_TRUE(SameRule(*rule, *MakeParamRule(kind.name, {})));
  }
  EXPECT_EQ(ParamRuleKinds().size(), 12u);
  EXPECT_EQ(DescribeRule(*MakeParamRule("harmonic", {{"a", 3}})), "harmonic(a=3)");
  EXPECT_EQ(DescribeRule(*MakeParamRule("stc", {})), "stc(initial_beta=1, c=1, tau=100)");
}

TEST(ParamRulesTest, BadParametersAreRefusedByName) {
  auto error = [](absl::string_view rule, const NamedParams& p) {
    absl::StatusOr<StepSizeRule> r = MakeParamRule(rule, p);
    EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument) << rule;
    return std::string(r.status().message());
  };
  EXPECT_EQ(error("nosuch", {}), "unknown step-size rule \"nosuch\"");
  EXPECT_EQ(error("harmonic", {{"b", 1}}), "harmonic: no parameter \"b\"; it has a");
  EXPECT_EQ(error("harmonic", {{"a", 1}, {"a", 2}}), "harmonic: parameter a given twice");
  EXPECT_EQ(error("harmonic", {{"a", 0}}), "harmonic: a must be in (0, 1e+12], got 0");
  EXPECT_EQ(error("polynomial", {{"p", std::nan("")}}),
            "polynomial: p must be in (0, 1], got nan");
  EXPECT_EQ(error("adam", {{"beta2", 1}}), "adam: beta2 must be in [0, 1), got 1");
  EXPECT_EQ(error("idbd", {{"min_beta", 0.5}, {"max_beta", 0.1}}),
            "idbd: min_beta (0.5) must not exceed max_beta (0.1)");
  EXPECT_EQ(error("ccpersist", {{"min_beta", 0.5}, {"max_beta", 0.1}}),
            "ccpersist: min_beta (0.5) must not exceed max_beta (0.1)");
  EXPECT_EQ(error("osa", {{"nu", std::numeric_limits<double>::infinity()}}),
            "osa: nu must be in (0, 1], got inf");
  EXPECT_FALSE(
      SameRule(*MakeParamRule("harmonic", {{"a", 3}}), *MakeParamRule("harmonic", {{"a", 4}})));
  EXPECT_FALSE(SameRule(*MakeParamRule("harmonic", {{"a", 1}}), *ReducingRule::Create()));
}

// Every rule keeps beta in [0, 1] and the state finite on hostile returns.
TEST(ParamRulesTest, StepsStayInRangeOnExtremeReturns) {
  const std::vector<double> z = {1e100, -1e100, 0, 1e-300, -1e100, 1e100, 5, 5, 5, -1e100};
  for (const ParamRuleKind& kind : ParamRuleKinds()) {
    Trace t = Feed(*MakeParamRule(kind.name, {}), z);
    for (double b : t.betas) {
      EXPECT_GE(b, 0.0) << kind.name;
      EXPECT_LE(b, 1.0) << kind.name;
    }
    EXPECT_TRUE(std::isfinite(t.last.estimate)) << kind.name;
    EXPECT_TRUE(std::isfinite(t.last.variance)) << kind.name;
    for (double s : t.last.rule_state) EXPECT_TRUE(std::isfinite(s)) << kind.name;
  }
}

}  // namespace
}  // namespace ccbeta
