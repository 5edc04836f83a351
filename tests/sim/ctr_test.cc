// The paper's Figure 1 and 2 claims about corrected truncated returns.

#include "sim/paper/ctr.h"

#include <map>

#include "gtest/gtest.h"

namespace ccbeta::paper {
namespace {

std::map<std::string, CtrRow> Index(const std::vector<CtrRow>& rows) {
  std::map<std::string, CtrRow> out;
  for (const CtrRow& r : rows) out[r.estimator + std::to_string(r.n) + r.stage] = r;
  return out;
}

TEST(CtrTest, Figure1LongerReturnsAreExactOneStepReturnsAreNotEarly) {
  const auto rows = Index(RunCtrExperiment(1, {}));
  for (const char* stage : {"early", "late"}) {
    const CtrRow& mc = rows.at(std::string("(A,0)2") + stage);
    EXPECT_EQ(mc.bias, 0.0) << stage;  // every length-2 return is exactly 0
    EXPECT_EQ(mc.variance, 0.0) << stage;
    EXPECT_GT(mc.samples, 0);
  }
  const CtrRow& early = rows.at("(A,0)1early");
  const CtrRow& late = rows.at("(A,0)1late");
  EXPECT_GT(early.bias, 0.0);  // Q0(B) = 1 > Q0(C) = 0
  EXPECT_GT(early.variance, 0.0);
  EXPECT_LT(late.variance, early.variance);
}

TEST(CtrTest, Figure2OneStepReturnsAreNoisyInTheNonMarkovDomain) {
  CtrOptions o;
  const auto rows = Index(RunCtrExperiment(2, o));
  for (const char* stage : {"early", "late"}) {
    for (const char* est : {"(A,0)", "(A,1)"}) {
      const CtrRow& mc = rows.at(std::string(est) + "2" + stage);
      EXPECT_EQ(mc.variance, 0.0) << est << stage;
      EXPECT_NEAR(mc.bias, 0.0, 1e-15) << est << stage;
      const CtrRow& one = rows.at(std::string(est) + "1" + stage);
      EXPECT_GT(one.variance, 0.001) << est << stage;
      EXPECT_GT(std::abs(one.bias), 0.1) << est << stage;  // gamma * Q(B,0) for both actions
    }
    // (B,0) sees 0 or 1 with equal chance whatever the return length:
    // variance 1/4 (1,000 Bernoulli samples, so within 0.03).
    EXPECT_NEAR(rows.at(std::string("(B,0)1") + stage).variance, 0.25, 0.03);
    EXPECT_EQ(rows.at(std::string("(B,0)1") + stage).variance,
              rows.at(std::string("(B,0)2") + stage).variance);
  }
}

TEST(CtrTest, SameSeedSameNumbers) {
  CtrOptions o;
  o.runs = 7;
  EXPECT_EQ(FormatCtrCsv(RunCtrExperiment(2, o)), FormatCtrCsv(RunCtrExperiment(2, o)));
  const std::string csv = FormatCtrCsv(RunCtrExperiment(1, o));
  EXPECT_EQ(csv.substr(0, csv.find('\n')), "estimator,n,stage,true_value,bias,variance,samples");
}

}  // namespace
}  // namespace ccbeta::paper
