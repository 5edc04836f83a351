// The tracking leaderboard (`ccbeta-paper tracking`): every step-size rule
// of the core, at its published defaults, on a set of scalar tracking tasks,
// over many seeds; beside each, the rule's best single setting per task from
// a small grid (marked as tuned: chosen on the same runs it is scored on).
//
// Tasks, 10,000 steps each, noise U(-0.25, 0.25) unless said:
//   exp1         the paper's experiment 1: mean 0 (the same signals as
//                `ccbeta-paper table1`)
//   exp2         the paper's experiment 2: mean 0, then 1 from step 401
//   random-walk  mean_t = mean_{t-1} + N(0, 0.01^2), from 0
//   sine         mean_t = sin(2 pi t / 1000)
//   square       mean 0 and 1 alternately, switching every 1,000 steps
//   heavy-tails  Student-t noise with 2 degrees of freedom, scale 0.1 (no
//                variance: outliers), mean 0, then 1 from step 5,001
//   noise-change mean 0; the noise widens to U(-1, 1) from step 5,001
//
// Per run: TSE = sum_t (Q_t - mean_t)^2; the standard deviation of the
// error Q_t - mean_t; and for each jump of the mean, the steps to cross:
// the smallest k >= 1 with Q at the k-th step after the jump on or past the
// new mean, "never" when not before the next jump (or the end).
//
// Noise: mt19937_64 seeded with std::seed_seq{seed, run, task}, 53 bits to
// [0, 1), Box-Muller by hand: the same seed gives the same numbers with any
// conforming standard library. exp1 and exp2 use the paper module's signals.

#ifndef CCBETA_SIM_PAPER_TRACKING_H_
#define CCBETA_SIM_PAPER_TRACKING_H_

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/step_size_rule.h"

namespace ccbeta::paper {

// One task's signal: z_t, mean_t, and the indices (0-based) where the mean
// jumps.
struct TrackingSignal {
  std::vector<double> signal, mean;
  std::vector<size_t> jumps;
};

// The task names, in the order above.
const std::vector<std::string>& TrackingTasks();

// InvalidArgument for an unknown task.
absl::StatusOr<TrackingSignal> MakeTrackingSignal(const std::string& task, uint64_t seed,
                                                  uint64_t run);

// A rule in the leaderboard: its defaults, and the grid its tuned column
// searches (one parameter).
struct Contender {
  std::string name;  // "ccbeta", "fixed-0.1", "idbd", ...
  StepSizeRule rule;
  std::string grid_param;                     // empty: nothing to tune
  std::vector<double> grid;                   // values of grid_param
  std::vector<StepSizeRule> grid_rules;       // the rule at each value
};

// Every rule of the core: the paper's (ccbeta and its two variants, fixed
// 0.1, reducing), then every parameter rule at its defaults.
std::vector<Contender> TrackingContenders();

// One contender on one task, over all runs.
struct TrackingRow {
  std::string task, rule;
  int runs = 0;
  double tse = 0, tse_sd = 0, error_sd = 0;
  // Over every jump of every run; absent for tasks without jumps, and when
  // the median event never crossed.
  std::optional<double> readapt_median;
  int jumps = 0, never_crossed = 0;
  // The best grid setting: its TSE and value (absent without a grid).
  std::optional<double> tuned_tse, tuned_value;
  std::string tuned_param;
  int rank = 0;  // by default-setting TSE within the task, 1 = lowest
};

struct TrackingOptions {
  int runs = 100;
  uint64_t seed = 1997;
  std::vector<std::string> tasks;  // empty: all
  // Empty: all. A name may also be "RULE:NAME=VALUE;..." for a parameter
  // rule at other settings (not tuned), e.g. "ccpersist:c_slow=4".
  std::vector<std::string> rules;
  bool tuned = true;
};

// InvalidArgument for runs < 1, an unknown task or rule.
absl::StatusOr<std::vector<TrackingRow>> RunTracking(const TrackingOptions& options);

// CSV columns:
//   task,rule,runs,tse,tse_sd,error_sd,readapt_median,jumps,never_crossed,
//   rank,tuned_param,tuned_value,tuned_tse
std::string FormatTrackingCsv(const std::vector<TrackingRow>& rows);

// A table per task, then the ranks across tasks.
std::string FormatTrackingText(const std::vector<TrackingRow>& rows,
                               const TrackingOptions& options);

// tracking.csv, tracking-tse.png (a heatmap of each rule's TSE relative to
// the best on each task) and tracking-traces.png (run 0 of every task for a
// few rules) in `dir`, rendered with gnuplot.
absl::Status WriteTrackingPlots(const std::vector<TrackingRow>& rows,
                                const TrackingOptions& options, const std::string& dir);

}  // namespace ccbeta::paper

#endif  // CCBETA_SIM_PAPER_TRACKING_H_
