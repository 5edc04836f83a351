// The paper's experiments against closed forms and against the paper.
//
// Statistical tolerances: a mean over R runs is compared with its expected
// value within 4 standard errors (sd / sqrt(R)), which a correct
// implementation fails about once in 16,000 seeds; the seed is fixed, so the
// outcome is deterministic. The closed forms are exact for this set-up, not
// asymptotic approximations, so no further slack is needed.

#include "sim/paper/experiments.h"

#include <cmath>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>

#include "gtest/gtest.h"
#include "sim/paper/figures.h"

namespace ccbeta::paper {
namespace {

constexpr double kSigma2 = 1.0 / 48.0;  // variance of U(-0.25, 0.25)
constexpr int kRuns = 100;

std::map<std::string, RuleSummary> ByName(const std::vector<RuleSummary>& rows) {
  std::map<std::string, RuleSummary> out;
  for (const RuleSummary& r : rows) out[r.rule->name] = r;
  return out;
}

class PaperExperimentsTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    rules_ = new std::vector<PaperRule>(PaperRules());
    ExperimentOptions options;
    options.runs = kRuns;
    exp1_ = new std::map<std::string, RuleSummary>(
        ByName(*RunExperiment(*rules_, /*step_change=*/false, options)));
    exp2_ = new std::map<std::string, RuleSummary>(
        ByName(*RunExperiment(*rules_, /*step_change=*/true, options)));
  }
  static void TearDownTestSuite() {
    delete exp1_;
    delete exp2_;
    delete rules_;
  }
  static std::vector<PaperRule>* rules_;
  static std::map<std::string, RuleSummary>* exp1_;
  static std::map<std::string, RuleSummary>* exp2_;
};
std::vector<PaperRule>* PaperExperimentsTest::rules_ = nullptr;
std::map<std::string, RuleSummary>* PaperExperimentsTest::exp1_ = nullptr;
std::map<std::string, RuleSummary>* PaperExperimentsTest::exp2_ = nullptr;

TEST(SignalTest, UniformNoiseOfTheRightWidthAndVariance) {
  const Signal s = MakeSignal(1997, 0, /*step_change=*/true);
  ASSERT_EQ(s.signal.size(), static_cast<size_t>(kSteps));
  double sum = 0.0, sq = 0.0;
  for (int t = 0; t < kSteps; ++t) {
    const double noise = s.signal[t] - s.mean[t];
    EXPECT_GE(noise, -0.25);
    EXPECT_LT(noise, 0.25);
    EXPECT_EQ(s.mean[t], t + 1 > kChangeAfter ? 1.0 : 0.0);
    sum += noise;
    sq += noise * noise;
  }
  // Mean 0 and variance 1/48 within 4 standard errors (sd of the noise
  // 0.144, sd of noise^2 about 0.0186 for this uniform).
  EXPECT_NEAR(sum / kSteps, 0.0, 4 * std::sqrt(kSigma2 / kSteps));
  EXPECT_NEAR(sq / kSteps, kSigma2, 4 * 0.0187 / std::sqrt(kSteps));
}

TEST(SignalTest, SameSeedSameSignalDifferentRunDifferentSignal) {
  EXPECT_EQ(MakeSignal(7, 3, false).signal, MakeSignal(7, 3, false).signal);
  EXPECT_NE(MakeSignal(7, 3, false).signal, MakeSignal(7, 4, false).signal);
  EXPECT_NE(MakeSignal(7, 3, false).signal, MakeSignal(8, 3, false).signal);
}

TEST_F(PaperExperimentsTest, FixedBetaMatchesClosedForms) {
  // Q_0 = mu = 0, so Q_t = beta * sum_{j<t} (1-beta)^j n_{t-j} and
  // E[Q_t^2] = v (1 - (1-beta)^{2t}) with v = beta sigma^2 / (2 - beta).
  for (double beta : {0.1, 0.2, 0.3, 0.4}) {
    const std::string name = "fixed-" + std::to_string(beta).substr(0, 3);
    const RuleSummary& row = exp1_->at(name);
    const double v = beta * kSigma2 / (2.0 - beta);
    double expected_tse = 0.0;
    for (int t = 1; t <= kSteps; ++t) {
      expected_tse += v * (1.0 - std::pow(1.0 - beta, 2.0 * t));
    }
    EXPECT_NEAR(row.tse_mean, expected_tse, 4 * row.tse_sd / std::sqrt(kRuns)) << name;
    // The series' own standard deviation against sqrt(v): 4 standard errors
    // of the mean, plus the downward bias of a variance taken about the
    // sample mean of a series whose correlation time is ~1/beta (relative
    // size 1/(N beta) <= 0.1%).
    EXPECT_NEAR(row.std_dev_mean, std::sqrt(v),
                4 * row.std_dev_sd / std::sqrt(kRuns) + 1e-3 * std::sqrt(v))
        << name;
  }
}

TEST_F(PaperExperimentsTest, ReducingBetaMatchesHarmonicSum) {
  // Q_t is the mean of t samples: E[Q_t^2] = sigma^2 / t, TSE = sigma^2 H_N.
  double harmonic = 0.0;
  for (int t = 1; t <= kSteps; ++t) harmonic += 1.0 / t;
  const RuleSummary& row = exp1_->at("reducing");
  EXPECT_NEAR(row.tse_mean, kSigma2 * harmonic, 4 * row.tse_sd / std::sqrt(kRuns));
}

TEST_F(PaperExperimentsTest, ReducingBetaNeverCrossesTheStep) {
  // After the change Q_t ~ (t - 400)/t < 1 for every t: the paper's ">9,600".
  EXPECT_EQ(exp2_->at("reducing").never_crossed, kRuns);
  EXPECT_FALSE(exp2_->at("reducing").crossing_median.has_value());
}

TEST_F(PaperExperimentsTest, CcBetaLandsInThePapersNeighbourhood) {
  // docs/PAPER.md's reading, as tight as it is stated: ccBeta's error
  // between fixed beta 0.1 and 0.2 (measured 18.4 against 11.0 and 23.2,
  // standard errors about 0.1 at 100 runs), and it re-adapts faster than
  // fixed beta 0.2 (median crossing 11 against 18).
  const double cc = exp1_->at("ccbeta").tse_mean;
  EXPECT_GT(cc, exp1_->at("fixed-0.1").tse_mean);
  EXPECT_LT(cc, exp1_->at("fixed-0.2").tse_mean);
  ASSERT_TRUE(exp2_->at("ccbeta").crossing_median.has_value());
  ASSERT_TRUE(exp2_->at("fixed-0.2").crossing_median.has_value());
  EXPECT_LT(*exp2_->at("ccbeta").crossing_median, *exp2_->at("fixed-0.2").crossing_median);
  EXPECT_EQ(exp2_->at("ccbeta").never_crossed, 0);
}

TEST(PaperOutputTest, SameSeedGivesBitIdenticalOutput) {
  const std::vector<PaperRule> rules = PaperRules();
  ExperimentOptions options;
  options.runs = 5;
  options.seed = 42;
  const std::string a = FormatTable2Csv(*RunExperiment(rules, true, options));
  const std::string b = FormatTable2Csv(*RunExperiment(rules, true, options));
  EXPECT_EQ(a, b);
  // And the estimates themselves, not just their printed summaries.
  const Signal s = MakeSignal(42, 0, true);
  EXPECT_EQ(RunRule(rules[0].rule, s, true).estimates, RunRule(rules[0].rule, s, true).estimates);
  options.seed = 43;
  EXPECT_NE(a, FormatTable2Csv(*RunExperiment(rules, true, options)));
}

TEST(PaperOutputTest, CsvHasTheContractColumnsAndOneRowPerRule) {
  const std::vector<PaperRule> rules = PaperRules();
  ExperimentOptions options;
  options.runs = 3;
  const std::string t1 = FormatTable1Csv(*RunExperiment(rules, false, options));
  const std::string t2 = FormatTable2Csv(*RunExperiment(rules, true, options));
  EXPECT_EQ(t1.substr(0, t1.find('\n')), "rule,runs,tse,tse_sd,std_dev");
  EXPECT_EQ(t2.substr(0, t2.find('\n')), "rule,runs,tse,tse_sd,crossing_median,never_crossed");
  for (const char* name : {"ccbeta", "fixed-0.1", "fixed-0.2", "fixed-0.3", "fixed-0.4",
                           "reducing", "ccbeta-cc2", "ccbeta-raw"}) {
    EXPECT_NE(t1.find(std::string("\n") + name + ",3,"), std::string::npos) << name;
    EXPECT_NE(t2.find(std::string("\n") + name + ",3,"), std::string::npos) << name;
  }
  // reducing never crosses: an empty median and all 3 runs counted.
  EXPECT_NE(t2.find("\nreducing,3,"), std::string::npos);
  const std::string reducing = t2.substr(t2.find("\nreducing,") + 1);
  EXPECT_EQ(reducing.substr(reducing.rfind(",,"), 4), ",,3\n");
  EXPECT_EQ(std::count(t1.begin(), t1.end(), '\n'), 9);
}

TEST(PaperOutputTest, RejectsZeroRuns) {
  ExperimentOptions options;
  options.runs = 0;
  EXPECT_EQ(RunExperiment(PaperRules(), false, options).status().code(),
            absl::StatusCode::kInvalidArgument);
}

std::string ReadFile(const std::filesystem::path& p) {
  std::ifstream in(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

TEST(FigureTest, WritesCsvScriptAndPng) {
  const std::filesystem::path dir =
      std::filesystem::path(::testing::TempDir()) / "ccbeta figures 'quoted'";
  std::filesystem::remove_all(dir);
  FigureOptions options;
  options.out_dir = dir.string();
  for (int number : {3, 4}) {
    ASSERT_TRUE(WriteFigure(number, options).ok()) << number;
    const std::string stem = "figure" + std::to_string(number);
    const std::string csv = ReadFile(dir / (stem + ".csv"));
    EXPECT_EQ(std::count(csv.begin(), csv.end(), '\n'), 1 + kFigureLastStep - kFigureFirstStep + 1);
    const std::string header = csv.substr(0, csv.find('\n'));
    EXPECT_EQ(header, number == 3
                          ? "step,signal,mean,fixed-0.1,fixed-0.2,fixed-0.3,fixed-0.4,reducing"
                          : "step,signal,mean,ccbeta,ccbeta_beta");
    const std::string png = ReadFile(dir / (stem + ".png"));
    ASSERT_GT(png.size(), 1000u);
    EXPECT_EQ(png.substr(1, 3), "PNG");
  }
  EXPECT_EQ(WriteFigure(5, options).code(), absl::StatusCode::kInvalidArgument);
  std::filesystem::remove_all(dir);  // (kept when an assertion ends the test early)
}

}  // namespace
}  // namespace ccbeta::paper
