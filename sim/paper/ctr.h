// The paper's corrected-truncated-return demonstrations (its Figures 1 and
// 2): how the bias and variance of the returns an estimator is fed depend on
// the return's length n, early and late in learning.
//
//  - Figure 1, a 4-state MDP: from A the one action leads to B or C with
//    equal probability; B's and C's one action terminates; every reward is
//    0. The 1-step CTR for (A,0) is gamma * max_a Q(B or C, a): its bias and
//    variance come from the initial estimates of B and C (here 1 and 0).
//    Returns of length n >= 2 are the actual return, 0: unbiased, no
//    variance.
//  - Figure 2, a 3-state NMDP: from A, action 0 or 1 leads to B; B's one
//    action terminates with reward 0 if the action from A was 0 and 1 if it
//    was 1 (the process is not Markov in B). Returns of length n >= 2 for
//    (A,0) and (A,1) are gamma * 0 and gamma * 1: no variance. 1-step CTRs
//    for both are gamma * Q(B,0), which moves as long as both actions are
//    tried: non-zero variance, and bias. (B,0) sees 0 or 1 whatever n.
//
// Two learners run side by side on the same episodes: one updates its
// Q-table (an `EstimatorTable`) with 1-step CTRs, the other with length-2
// CTRs, which in these domains are the full Monte Carlo returns. The action
// from A in the NMDP is uniformly random (both are always tried, as active
// exploration would). Statistics are over the returns fed to each estimator
// in an early and a late window of episodes, pooled over runs.

#ifndef CCBETA_SIM_PAPER_CTR_H_
#define CCBETA_SIM_PAPER_CTR_H_

#include <cstdint>
#include <string>
#include <vector>

#include "core/step_size_rule.h"

namespace ccbeta::paper {

struct CtrOptions {
  int runs = 100;
  int episodes = 1000;
  int window = 10;     // episodes in each of the early and late windows
  double gamma = 0.9;
  uint64_t seed = 1997;
  StepSizeRule rule = *CcBetaRule::Create({});
};

struct CtrRow {
  std::string estimator;  // "(A,0)", ...
  int n;                  // return length: 1, or 2 (= Monte Carlo here)
  std::string stage;      // "early" or "late"
  double true_value;
  double bias;            // mean return - true value
  double variance;        // of the returns (population)
  int samples;
  std::string paper;      // what the paper predicts for this row
};

// Figure 1 (`figure` = 1) or Figure 2 (2).
std::vector<CtrRow> RunCtrExperiment(int figure, const CtrOptions& options);

std::string FormatCtrText(int figure, const std::vector<CtrRow>& rows, const CtrOptions& o);
// Columns: estimator,n,stage,true_value,bias,variance,samples
std::string FormatCtrCsv(const std::vector<CtrRow>& rows);

}  // namespace ccbeta::paper

#endif  // CCBETA_SIM_PAPER_CTR_H_
