// The step-size rules against values worked out by hand from the paper's
// equations (9)-(11) and its pseudo-code. Each expected number below is
// derived in the comment beside it; the tolerance is 1e-12 (the arithmetic is
// a handful of operations on doubles).

#include "core/step_size_rule.h"

#include <cmath>
#include <limits>
#include <vector>

#include "core/estimator_table.h"
#include "gtest/gtest.h"
#include "tests/core/feed.h"

namespace ccbeta {
namespace {

constexpr double kTol = 1e-12;

CcBetaRule::Params Paper() { return {}; }

using testing::Feed;
using testing::Trace;

StepSizeRule CcBeta(const CcBetaRule::Params& p) {
  absl::StatusOr<CcBetaRule> rule = CcBetaRule::Create(p);
  EXPECT_TRUE(rule.ok()) << rule.status();
  return *rule;
}

TEST(CcBetaRuleTest, FirstUpdateTakesFullStep) {
  // D_1 = 0.5, sgn = 1; sum_square_err_0 = 0, so the denominator of (11) is
  // 0 and cc_1 = 1, beta_1 = 1 * MAX_BETA = 1: Q_1 = z_1.
  Trace t = Feed(CcBeta(Paper()), {0.5}, /*initial_estimate=*/3.0);
  EXPECT_EQ(t.ccs[0], 1.0);
  EXPECT_EQ(t.betas[0], 1.0);
  EXPECT_EQ(t.estimates[0], 0.5);
  EXPECT_EQ(t.last.count, 1u);
  // variance_1 = (1 - 1) * (0 + 1 * D^2) = 0.
  EXPECT_EQ(t.last.variance, 0.0);
}

TEST(CcBetaRuleTest, SignNormalisationByHand) {
  // z = 0.5, 0.7, 0.0 with K = 0.9.
  // i=1: e=+1, sse=1, sp=0, cc=1, beta=1, Q=0.5.
  // i=2: D=0.2, e=+1, sse=0.9*1+1=1.9, sp=0.9*0+1*1=1, cc=1/sqrt(1.9*1),
  //      beta=cc, Q=0.5+0.2*cc.
  // i=3: D=-Q_2, e=-1, sse=0.9*1.9+1=2.71, sp=0.9*1-1=-0.1,
  //      cc=-0.1/sqrt(2.71*1.9) < 0, beta=MIN_BETA=0.01.
  Trace t = Feed(CcBeta(Paper()), {0.5, 0.7, 0.0});
  const double cc2 = 1.0 / std::sqrt(1.9);
  EXPECT_NEAR(t.ccs[1], cc2, kTol);
  EXPECT_NEAR(t.betas[1], cc2, kTol);
  const double q2 = 0.5 + cc2 * 0.2;
  EXPECT_NEAR(t.estimates[1], q2, kTol);
  EXPECT_NEAR(t.ccs[2], -0.1 / std::sqrt(2.71 * 1.9), kTol);
  EXPECT_EQ(t.betas[2], 0.01);
  EXPECT_NEAR(t.estimates[2], q2 + 0.01 * (0.0 - q2), kTol);
  EXPECT_NEAR(t.last.rule_state[0], 2.71, kTol);
  EXPECT_NEAR(t.last.rule_state[1], -0.1, kTol);
  EXPECT_EQ(t.last.rule_state[2], -1.0);
  EXPECT_EQ(t.last.count, 3u);
}

TEST(CcBetaRuleTest, RawNormalisationDiffersFromSign) {
  // Same returns, raw errors. i=1: e=0.5, sse=0.25, cc=1, Q=0.5.
  // i=2: e=0.2, sse=0.9*0.25+0.04=0.265, sp=0.2*0.5=0.1,
  //      cc=0.1/sqrt(0.265*0.25)=0.38851..., against 0.72548... with sign.
  CcBetaRule::Params p = Paper();
  p.normalisation = CcBetaRule::Normalisation::kRaw;
  Trace t = Feed(CcBeta(p), {0.5, 0.7});
  EXPECT_NEAR(t.ccs[1], 0.1 / std::sqrt(0.265 * 0.25), kTol);
  EXPECT_NEAR(t.betas[1], 0.1 / std::sqrt(0.265 * 0.25), kTol);
  EXPECT_NEAR(t.last.rule_state[0], 0.265, kTol);
  EXPECT_NEAR(t.last.rule_state[2], 0.2, kTol);
  EXPECT_NE(t.betas[1], Feed(CcBeta(Paper()), {0.5, 0.7}).betas[1]);
}

TEST(CcBetaRuleTest, Cc2WeightingSquaresPositiveCc) {
  // cc_2 = 1/sqrt(1.9) as above, so beta_2 = cc_2^2 * MAX_BETA = 1/1.9.
  CcBetaRule::Params p = Paper();
  p.weighting = CcBetaRule::Weighting::kCc2;
  Trace t = Feed(CcBeta(p), {0.5, 0.7, 0.0});
  EXPECT_EQ(t.betas[0], 1.0);
  EXPECT_NEAR(t.betas[1], 1.0 / 1.9, kTol);
  // A negative cc still gives MIN_BETA, not cc^2 > 0.
  EXPECT_LT(t.ccs[2], 0.0);
  EXPECT_EQ(t.betas[2], 0.01);
}

TEST(CcBetaRuleTest, ClampsAtMaxBeta) {
  // MAX_BETA = 0.5 scales: beta_1 = 1 * 0.5; beta_2 = 0.5/sqrt(1.9).
  CcBetaRule::Params p = Paper();
  p.max_beta = 0.5;
  Trace t = Feed(CcBeta(p), {0.5, 0.7});
  EXPECT_EQ(t.betas[0], 0.5);
  EXPECT_NEAR(t.estimates[0], 0.25, kTol);
  EXPECT_NEAR(t.betas[1], 0.5 / std::sqrt(1.9), kTol);
}

TEST(CcBetaRuleTest, ClampsAtMinBeta) {
  // MIN_BETA = 0.8 lifts beta_2 = 0.72548... to 0.8, and beta_3 (cc < 0) too.
  CcBetaRule::Params p = Paper();
  p.min_beta = 0.8;
  Trace t = Feed(CcBeta(p), {0.5, 0.7, 0.0});
  EXPECT_EQ(t.betas[0], 1.0);
  EXPECT_EQ(t.betas[1], 0.8);
  EXPECT_EQ(t.betas[2], 0.8);
}

TEST(CcBetaRuleTest, NegativeCcGivesMinBeta) {
  // Alternating errors: z = 1, -1, 1 from Q_0 = 0. i=1: Q=1. i=2: D=-2,
  // e=-1, sp=-1, cc=-1/sqrt(1.9) -> 0.01. Q=1-0.02=0.98. i=3: D=0.02, e=+1,
  // sp=-0.9-1=-1.9 -> 0.01.
  Trace t = Feed(CcBeta(Paper()), {1.0, -1.0, 1.0});
  EXPECT_NEAR(t.ccs[1], -1.0 / std::sqrt(1.9), kTol);
  EXPECT_EQ(t.betas[1], 0.01);
  EXPECT_NEAR(t.estimates[1], 0.98, kTol);
  EXPECT_NEAR(t.ccs[2], -1.9 / std::sqrt(2.71 * 1.9), kTol);
  EXPECT_EQ(t.betas[2], 0.01);
}

TEST(CcBetaRuleTest, ZeroErrorGivesZeroCcAfterTheStart) {
  // i=1: Q=0.5. i=2: z=0.5, D=0, sgn(0)=0: sse=0.9, sp=0.9*0+0*1=0,
  // cc=0/sqrt(0.9*1)=0 -> beta=MIN_BETA; Q unchanged.
  Trace t = Feed(CcBeta(Paper()), {0.5, 0.5});
  EXPECT_EQ(t.ccs[1], 0.0);
  EXPECT_EQ(t.betas[1], 0.01);
  EXPECT_EQ(t.estimates[1], 0.5);
  EXPECT_EQ(t.last.rule_state[2], 0.0);
}

TEST(CcBetaRuleTest, ZeroErrorAtTheStartKeepsDenominatorZero) {
  // Q_0 = 0 and z = 0: sgn(0) = 0, so sse stays 0 and the paper's rule gives
  // cc = 1 (a full step, which moves nothing). The first non-zero error still
  // sees sse_{i-1} = 0 and takes a full step.
  Trace t = Feed(CcBeta(Paper()), {0.0, 0.0, 2.0});
  EXPECT_EQ(t.ccs[0], 1.0);
  EXPECT_EQ(t.ccs[1], 1.0);
  EXPECT_EQ(t.estimates[1], 0.0);
  EXPECT_EQ(t.betas[2], 1.0);
  EXPECT_EQ(t.estimates[2], 2.0);
}

TEST(CcBetaRuleTest, KZeroUsesOnlyTheLastTwoErrors) {
  // K=0: sse_i = e_i^2, sp_i = e_i e_{i-1}, so cc_i = e_i e_{i-1} = +-1.
  // z = 1, 2, 0: i=2 D=1 (same sign) -> cc=1, beta=1, Q=2; i=3 D=-2 -> cc=-1.
  CcBetaRule::Params p = Paper();
  p.k = 0.0;
  Trace t = Feed(CcBeta(p), {1.0, 2.0, 0.0});
  EXPECT_EQ(t.ccs[1], 1.0);
  EXPECT_EQ(t.betas[1], 1.0);
  EXPECT_EQ(t.estimates[1], 2.0);
  EXPECT_EQ(t.ccs[2], -1.0);
  EXPECT_EQ(t.betas[2], 0.01);
  EXPECT_EQ(t.last.rule_state[0], 1.0);
  EXPECT_EQ(t.last.rule_state[1], -1.0);
}

TEST(CcBetaRuleTest, KOneNeverForgets) {
  // K=1: z = 1, 2, 0. i=2: sse=2, sp=1, cc=1/sqrt(2*1), Q=1+cc.
  // i=3: e=-1, sse=3, sp=1-1=0, cc=0 -> MIN_BETA. (With K=0.9 it would be
  // sp=-0.1, cc<0: same beta, different cc.)
  CcBetaRule::Params p = Paper();
  p.k = 1.0;
  Trace t = Feed(CcBeta(p), {1.0, 2.0, 0.0});
  EXPECT_NEAR(t.ccs[1], 1.0 / std::sqrt(2.0), kTol);
  EXPECT_NEAR(t.estimates[1], 1.0 + 1.0 / std::sqrt(2.0), kTol);
  EXPECT_EQ(t.ccs[2], 0.0);
  EXPECT_EQ(t.betas[2], 0.01);
  EXPECT_EQ(t.last.rule_state[0], 3.0);
}

TEST(CcBetaRuleTest, PersistentErrorsRaiseBetaTowardsMax) {
  // A constant return above the estimate keeps every error positive (while Q
  // is still visibly below it), so every e_i = 1:
  // sse_i = sum_{j<i} K^j = (1 - K^i)/(1 - K), sp_i = sse_{i-1}, and
  // cc_i = sse_{i-1}/sqrt(sse_i * sse_{i-1}) = sqrt(sse_{i-1}/sse_i) -> 1.
  std::vector<double> returns(20, 1.0);
  CcBetaRule::Params p = Paper();
  p.max_beta = 0.5;  // so Q approaches 1 without reaching it in one step
  Trace t = Feed(CcBeta(p), returns, -5.0);
  auto sse = [](int i) { return (1.0 - std::pow(0.9, i)) / 0.1; };
  for (int i = 2; i <= 20; ++i) {
    EXPECT_NEAR(t.betas[i - 1], 0.5 * std::sqrt(sse(i - 1) / sse(i)), 1e-9) << i;
  }
  EXPECT_GT(t.betas[19], 0.49);
}

TEST(CcBetaRuleTest, RejectsInvalidParametersNamingThem) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  struct Case {
    CcBetaRule::Params params;
    const char* names;
  };
  auto with = [](auto mutate) {
    CcBetaRule::Params p;
    mutate(p);
    return p;
  };
  const std::vector<Case> cases = {
      {with([](auto& p) { p.k = -0.1; }), "k must"},
      {with([](auto& p) { p.k = 1.5; }), "k must"},
      {with([&](auto& p) { p.k = nan; }), "k must"},
      {with([](auto& p) { p.min_beta = -0.01; }), "min_beta"},
      {with([](auto& p) { p.max_beta = 1.01; }), "max_beta"},
      {with([&](auto& p) { p.max_beta = nan; }), "max_beta"},
      {with([](auto& p) {
         p.min_beta = 0.6;
         p.max_beta = 0.5;
       }),
       "must not exceed max_beta"},
      {with([](auto& p) { p.normalisation = static_cast<CcBetaRule::Normalisation>(7); }),
       "normalisation"},
      {with([](auto& p) { p.weighting = static_cast<CcBetaRule::Weighting>(7); }),
       "weighting"},
  };
  for (const Case& c : cases) {
    absl::StatusOr<CcBetaRule> rule = CcBetaRule::Create(c.params);
    ASSERT_FALSE(rule.ok()) << c.names;
    EXPECT_EQ(rule.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_NE(rule.status().message().find(c.names), absl::string_view::npos)
        << rule.status();
  }
  // The edges themselves are valid.
  EXPECT_TRUE(CcBetaRule::Create(with([](auto& p) {
                p.k = 0;
                p.min_beta = 0;
                p.max_beta = 0;
              })).ok());
  EXPECT_TRUE(CcBetaRule::Create(with([](auto& p) {
                p.k = 1;
                p.min_beta = 1;
                p.max_beta = 1;
              })).ok());
}

TEST(FixedRuleTest, ConstantStepByHand) {
  // beta = 0.25, Q_0 = 0, z = 1, 1: Q_1 = 0.25, Q_2 = 0.25 + 0.25 * 0.75.
  // variance_1 = 0.75 * (0 + 0.25 * 1) = 0.1875;
  // variance_2 = 0.75 * (0.1875 + 0.25 * 0.5625).
  Trace t = Feed(*FixedRule::Create(0.25), {1.0, 1.0});
  EXPECT_EQ(t.betas[0], 0.25);
  EXPECT_EQ(t.estimates[0], 0.25);
  EXPECT_EQ(t.estimates[1], 0.4375);
  EXPECT_EQ(t.ccs[1], 0.0);
  EXPECT_NEAR(t.last.variance, 0.75 * (0.1875 + 0.25 * 0.5625), kTol);
}

TEST(FixedRuleTest, RejectsBetaOutsideZeroOne) {
  for (double beta : {0.0, -0.1, 1.0000001, std::numeric_limits<double>::quiet_NaN(),
                      std::numeric_limits<double>::infinity()}) {
    absl::StatusOr<FixedRule> rule = FixedRule::Create(beta);
    ASSERT_FALSE(rule.ok()) << beta;
    EXPECT_EQ(rule.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_NE(rule.status().message().find("beta"), absl::string_view::npos);
  }
  EXPECT_TRUE(FixedRule::Create(1.0).ok());
}

TEST(ReducingRuleTest, RunningMeanAndPopulationVariance) {
  // beta_i = 1/i: Q_4 = mean(1, 2, 3, 4) = 2.5, whatever Q_0;
  // variance = mean of squared deviations = (2.25 + 0.25 + 0.25 + 2.25)/4.
  Trace t = Feed(*ReducingRule::Create(), {1.0, 2.0, 3.0, 4.0}, /*initial_estimate=*/100.0);
  EXPECT_EQ(t.betas[0], 1.0);
  EXPECT_EQ(t.betas[1], 0.5);
  EXPECT_NEAR(t.betas[2], 1.0 / 3.0, kTol);
  EXPECT_EQ(t.betas[3], 0.25);
  EXPECT_NEAR(t.last.estimate, 2.5, kTol);
  EXPECT_NEAR(t.last.variance, 1.25, kTol);
}

TEST(StepSizeRuleTest, NamesAndDescriptions) {
  EXPECT_EQ(RuleName(CcBeta(Paper())), "ccbeta");
  EXPECT_EQ(RuleName(*FixedRule::Create(0.1)), "fixed");
  EXPECT_EQ(RuleName(*ReducingRule::Create()), "reducing");
  EXPECT_EQ(DescribeRule(CcBeta(Paper())),
            "ccbeta(k=0.9, min_beta=0.01, max_beta=1, normalisation=sign, weighting=cc)");
  EXPECT_EQ(DescribeRule(*FixedRule::Create(0.1)), "fixed(beta=0.1)");
}

TEST(StepSizeRuleTest, SameRuleComparesKindAndParameters) {
  CcBetaRule::Params other = Paper();
  other.k = 0.8;
  EXPECT_TRUE(SameRule(CcBeta(Paper()), CcBeta(Paper())));
  EXPECT_FALSE(SameRule(CcBeta(Paper()), CcBeta(other)));
  EXPECT_FALSE(SameRule(*FixedRule::Create(0.1), *FixedRule::Create(0.2)));
  EXPECT_FALSE(SameRule(*FixedRule::Create(1.0), *ReducingRule::Create()));
  EXPECT_TRUE(SameRule(*ReducingRule::Create(), *ReducingRule::Create()));
}

}  // namespace
}  // namespace ccbeta
