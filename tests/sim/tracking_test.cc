// The tracking leaderboard: its tasks are what tracking.h says, it agrees
// with the paper's tables where they overlap, and ccPersist meets the targets
// docs/RULES.md states for it.
//
// Statistical checks use fixed seeds, so their outcomes are deterministic;
// tolerances are 4 standard errors where a mean is compared with its
// expectation.

#include "sim/paper/tracking.h"

#include <cmath>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>

#include "gtest/gtest.h"
#include "sim/paper/experiments.h"

namespace ccbeta::paper {
namespace {

TrackingSignal Signal(const std::string& task, uint64_t run = 0) {
  absl::StatusOr<TrackingSignal> s = MakeTrackingSignal(task, 1997, run);
  EXPECT_TRUE(s.ok()) << s.status();
  return *s;
}

double NoiseVariance(const TrackingSignal& s, size_t from, size_t to) {
  double sum = 0, sq = 0;
  for (size_t t = from; t < to; ++t) {
    const double e = s.signal[t] - s.mean[t];
    sum += e;
    sq += e * e;
  }
  const double n = static_cast<double>(to - from);
  return sq / n - (sum / n) * (sum / n);
}

TEST(TrackingSignalTest, TasksAreAsDocumented) {
  // exp1 and exp2 are the paper module's own signals.
  const paper::Signal paper2 = MakeSignal(1997, 3, /*step_change=*/true);
  const TrackingSignal exp2 = Signal("exp2", 3);
  EXPECT_EQ(exp2.signal, paper2.signal);
  EXPECT_EQ(exp2.jumps, std::vector<size_t>{400});
  EXPECT_TRUE(Signal("exp1").jumps.empty());

  const TrackingSignal square = Signal("square");
  EXPECT_EQ(square.jumps, (std::vector<size_t>{1000, 2000, 3000, 4000, 5000, 6000, 7000, 8000,
                                               9000}));
  EXPECT_EQ(square.mean[999], 0.0);
  EXPECT_EQ(square.mean[1000], 1.0);

  const TrackingSignal sine = Signal("sine");
  EXPECT_NEAR(sine.mean[249], 1.0, 1e-12);  // t = 250: sin(pi/2)
  EXPECT_TRUE(sine.jumps.empty());

  // The walk's increments: N(0, 0.01^2) over 9,999 steps, variance within 4
  // standard errors (sd of a sample variance of normals: sigma^2 sqrt(2/n)).
  const TrackingSignal walk = Signal("random-walk");
  double sq = 0;
  for (size_t t = 1; t < walk.mean.size(); ++t) {
    const double d = walk.mean[t] - walk.mean[t - 1];
    sq += d * d;
  }
  const double n = static_cast<double>(walk.mean.size() - 1);
  EXPECT_NEAR(sq / n, 1e-4, 4 * 1e-4 * std::sqrt(2 / n));

  // The noise widens fourfold at step 5,001: variance 1/48, then 16/48.
  const TrackingSignal widening = Signal("noise-change");
  EXPECT_NEAR(NoiseVariance(widening, 0, 5000), 1.0 / 48, 4 * (1.0 / 48) * std::sqrt(0.8 / 5000));
  EXPECT_NEAR(NoiseVariance(widening, 5000, 10000), 16.0 / 48,
              4 * (16.0 / 48) * std::sqrt(0.8 / 5000));
  EXPECT_TRUE(widening.jumps.empty());

  // Student-t(2) noise: heavy tails (some |noise| beyond 30 scale units in
  // 10,000 draws: P(|t_2| > 30) is about 1.1e-3), yet a median near 0.
  const TrackingSignal heavy = Signal("heavy-tails");
  EXPECT_EQ(heavy.jumps, std::vector<size_t>{5000});
  int outliers = 0;
  for (size_t t = 0; t < heavy.signal.size(); ++t) {
    if (std::fabs(heavy.signal[t] - heavy.mean[t]) > 3.0) ++outliers;
  }
  EXPECT_GE(outliers, 2);
  EXPECT_LE(outliers, 30);

  EXPECT_EQ(Signal("sine", 1).signal == Signal("sine", 2).signal, false);
  EXPECT_EQ(MakeTrackingSignal("nosuch", 1, 0).status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(TrackingTest, AgreesWithThePapersTables) {
  TrackingOptions options;
  options.runs = 20;
  options.tasks = {"exp1", "exp2"};
  options.rules = {"ccbeta", "reducing"};
  options.tuned = false;
  absl::StatusOr<std::vector<TrackingRow>> rows = RunTracking(options);
  ASSERT_TRUE(rows.ok()) << rows.status();
  ASSERT_EQ(rows->size(), 4u);
  ExperimentOptions paper;
  paper.runs = 20;
  const std::vector<PaperRule> rules = PaperRules();
  const std::vector<RuleSummary> t1 = *RunExperiment(rules, false, paper);
  const std::vector<RuleSummary> t2 = *RunExperiment(rules, true, paper);
  auto paper_row = [&](const std::vector<RuleSummary>& t, const std::string& name) {
    for (const RuleSummary& r : t) {
      if (r.rule->name == name) return r;
    }
    return RuleSummary{};
  };
  for (const TrackingRow& r : *rows) {
    const RuleSummary p = paper_row(r.task == "exp1" ? t1 : t2, r.rule);
    EXPECT_DOUBLE_EQ(r.tse, p.tse_mean) << r.task << " " << r.rule;
    if (r.task == "exp2" && r.rule == "ccbeta") {
      ASSERT_TRUE(r.readapt_median.has_value());
      EXPECT_EQ(*r.readapt_median, *p.crossing_median);
    }
  }
}

// The targets of the issue that asked for ccPersist, over 100 runs: on seed
// 1997, the seed its defaults were chosen on, and on 2718, a seed held out
// from that choice (measured there: exp1 TSE 0.53, exp2 2.30, re-adapting in
// 4 steps, and below ccBeta on every other task).
class CcPersistTargetsTest : public ::testing::TestWithParam<uint64_t> {};

INSTANTIATE_TEST_SUITE_P(ChosenAndHeldOutSeeds, CcPersistTargetsTest,
                         ::testing::Values(uint64_t{1997}, uint64_t{2718}));

TEST_P(CcPersistTargetsTest, CcPersistMeetsItsTargets) {
  TrackingOptions options;
  options.rules = {"ccbeta", "ccpersist"};
  options.tuned = false;
  options.seed = GetParam();
  absl::StatusOr<std::vector<TrackingRow>> rows = RunTracking(options);
  ASSERT_TRUE(rows.ok()) << rows.status();
  std::map<std::pair<std::string, std::string>, TrackingRow> cell;
  for (const TrackingRow& r : *rows) cell[{r.task, r.rule}] = r;
  auto at = [&](const std::string& task, const std::string& rule) { return cell[{task, rule}]; };
  EXPECT_LE(at("exp1", "ccpersist").tse, 1.0);
  EXPECT_LE(at("exp2", "ccpersist").tse, 15.0);
  ASSERT_TRUE(at("exp2", "ccpersist").readapt_median.has_value());
  EXPECT_LE(*at("exp2", "ccpersist").readapt_median, 20.0);
  for (const std::string& task : TrackingTasks()) {
    if (task == "exp1" || task == "exp2") continue;
    EXPECT_LE(at(task, "ccpersist").tse, 1.25 * at(task, "ccbeta").tse) << task;
  }
}

TEST(TrackingTest, TunedIsNeverWorseThanTheDefaultInItsGrid) {
  TrackingOptions options;
  options.runs = 5;
  options.tasks = {"sine"};
  absl::StatusOr<std::vector<TrackingRow>> rows = RunTracking(options);
  ASSERT_TRUE(rows.ok()) << rows.status();
  EXPECT_EQ(rows->size(), TrackingContenders().size());
  for (const TrackingRow& r : *rows) {
    if (r.rule == "reducing") {
      EXPECT_FALSE(r.tuned_tse.has_value());
      continue;
    }
    ASSERT_TRUE(r.tuned_tse.has_value()) << r.rule;
    // Every grid holds the rule's default value, so the best of the grid is
    // at most the default's TSE.
    EXPECT_LE(*r.tuned_tse, r.tse * (1 + 1e-12)) << r.rule;
  }
}

TEST(TrackingTest, BadOptionsAreRefused) {
  TrackingOptions options;
  options.runs = 0;
  EXPECT_EQ(RunTracking(options).status().code(), absl::StatusCode::kInvalidArgument);
  options.runs = 1;
  options.rules = {"nosuch"};
  EXPECT_EQ(RunTracking(options).status().code(), absl::StatusCode::kInvalidArgument);
  options.rules = {};
  options.tasks = {"nosuch"};
  EXPECT_EQ(RunTracking(options).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(TrackingTest, WritesCsvAndPlots) {
  const std::filesystem::path dir = std::filesystem::path(::testing::TempDir()) / "tracking out";
  std::filesystem::remove_all(dir);
  TrackingOptions options;
  options.runs = 2;
  options.tuned = false;
  absl::StatusOr<std::vector<TrackingRow>> rows = RunTracking(options);
  ASSERT_TRUE(rows.ok());
  ASSERT_TRUE(WriteTrackingPlots(*rows, options, dir.string()).ok());
  auto read = [&](const std::string& name) {
    std::ifstream in(dir / name, std::ios::binary);
    return std::string(std::istreambuf_iterator<char>(in), {});
  };
  const std::string csv = read("tracking.csv");
  EXPECT_EQ(csv.substr(0, csv.find('\n')),
            "task,rule,runs,tse,tse_sd,error_sd,readapt_median,jumps,never_crossed,rank,"
            "tuned_param,tuned_value,tuned_tse");
  EXPECT_EQ(static_cast<size_t>(std::count(csv.begin(), csv.end(), '\n')),
            1 + TrackingTasks().size() * TrackingContenders().size());
  for (const char* png : {"tracking-tse.png", "tracking-traces.png"}) {
    const std::string bytes = read(png);
    ASSERT_GT(bytes.size(), 1000u) << png;
    EXPECT_EQ(bytes.substr(1, 3), "PNG") << png;
  }
  std::filesystem::remove_all(dir);  // (kept when an assertion ends the test early)
}

}  // namespace
}  // namespace ccbeta::paper
