// The simulation experiments of Pendrith & Ryan (1997), section "Experimental
// Results": one scalar on-line estimator tracking a noisy signal for 10,000
// steps, under each step-size rule of the paper's Tables 1 and 2.
//
//  - Experiment 1 (noisy zero): z_t = U(-0.25, 0.25). Total squared error of
//    the estimate against the true mean 0, and the standard deviation of the
//    estimate.
//  - Experiment 2 (noisy step): the same, but the mean is 1 from step 401 on.
//    Total squared error, and steps to crossing: the number of steps after
//    the change until the estimate first reaches >= 1.
//
// Definitions used throughout (the paper does not spell them out):
//  - Q_t is the estimate after the t-th update, t = 1..10,000, starting from
//    Q_0 = 0; TSE = sum_t (Q_t - mu_t)^2 with mu_t the mean of z_t.
//  - The standard deviation is that of the series Q_1..Q_N about its own
//    mean (population form).
//  - Steps to crossing is the smallest k >= 1 with Q_{400+k} >= 1, or none
//    within the horizon (k <= 9,600).
//
// The paper reports single runs; here every statistic is over `runs`
// independent noise sequences. Run r uses the Mersenne Twister mt19937_64
// seeded through std::seed_seq{seed, r}, whose output sequence the C++
// standard fixes, and maps 53 bits to [0, 1) by hand, so the same seed gives
// bit-identical results with any conforming standard library. Within a run,
// every rule sees the same noise (common random numbers), which makes the
// comparison between rules sharper than independent noise would.
//
// Every update goes through `EstimatorTable::Apply`, the same kernel the
// service runs.

#ifndef CCBETA_SIM_PAPER_EXPERIMENTS_H_
#define CCBETA_SIM_PAPER_EXPERIMENTS_H_

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/step_size_rule.h"

namespace ccbeta::paper {

inline constexpr int kSteps = 10000;
inline constexpr int kChangeAfter = 400;     // experiment 2: mean is 1 from step 401
inline constexpr double kNoiseHalfWidth = 0.25;

// One row of the paper's tables, and the paper's published single-run value
// where it has one.
struct PaperRule {
  std::string name;  // "ccbeta", "fixed-0.1", ..., "reducing", "ccbeta-cc2", "ccbeta-raw"
  StepSizeRule rule;
  std::optional<double> published_tse1, published_std_dev1, published_tse2;
  std::optional<std::string> published_crossing;  // as printed: "10", ">9,600"
};

// The rules of Tables 1 and 2 in the paper's order, then the ccBeta variants
// the paper mentions but does not tabulate.
std::vector<PaperRule> PaperRules();

// One noise sequence: `signal[t-1]` = z_t, `mean[t-1]` = mu_t, t = 1..kSteps.
struct Signal {
  std::vector<double> signal;
  std::vector<double> mean;
};
Signal MakeSignal(uint64_t seed, uint64_t run, bool step_change);

// What one rule did on one signal.
struct RunResult {
  std::vector<double> estimates;  // Q_1..Q_N
  std::vector<double> betas;      // beta_1..beta_N
  double tse = 0.0;
  double std_dev = 0.0;
  std::optional<int> crossing;    // experiment 2 only
};
RunResult RunRule(const StepSizeRule& rule, const Signal& signal, bool step_change);

// One rule's statistics over all runs.
struct RuleSummary {
  const PaperRule* rule;
  int runs = 0;
  double tse_mean = 0.0, tse_sd = 0.0;
  double std_dev_mean = 0.0, std_dev_sd = 0.0;
  // Experiment 2. Runs that never crossed count as later than any that did,
  // so the median is a true order statistic; absent when the median run
  // never crossed.
  std::optional<double> crossing_median, crossing_p25, crossing_p75;
  int never_crossed = 0;
};

struct ExperimentOptions {
  int runs = 100;
  uint64_t seed = 1997;
};

// Experiment 1 (step_change false) or 2 (true) for every rule of
// `PaperRules()`. InvalidArgument when runs < 1.
absl::StatusOr<std::vector<RuleSummary>> RunExperiment(const std::vector<PaperRule>& rules,
                                                       bool step_change,
                                                       const ExperimentOptions& options);

// Table 1 / Table 2 as the program prints them. CSV columns:
//   table1: rule,runs,tse,tse_sd,std_dev
//   table2: rule,runs,tse,tse_sd,crossing_median,never_crossed
// (crossing_median is empty when the median run never crossed).
std::string FormatTable1Csv(const std::vector<RuleSummary>& rows);
std::string FormatTable2Csv(const std::vector<RuleSummary>& rows);
std::string FormatTable1Text(const std::vector<RuleSummary>& rows, const ExperimentOptions& o);
std::string FormatTable2Text(const std::vector<RuleSummary>& rows, const ExperimentOptions& o);

}  // namespace ccbeta::paper

#endif  // CCBETA_SIM_PAPER_EXPERIMENTS_H_
