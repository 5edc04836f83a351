// Learners for the hexapod, simulated (sim/hexapod) or real (robot/bridge):
// C-Trace (Pendrith & Ryan 1996), in
// its multiple-visit and first-visit forms, and 1-step Q-learning, each
// reading and updating its Q-table through a `QStore`.
//
// The rule implemented for C-Trace. Actions are epsilon-greedy. A trace is
// the run of steps since the last exploratory (non-greedy) action. When the
// next exploratory action is about to be taken in state s_t, the trace is
// closed: each visit i in it gets the corrected truncated return
//
//   R_i = r_i + gamma r_{i+1} + ... + gamma^{t-1-i} r_{t-1} + gamma^{t-i} max_a Q(s_t, a),
//
// the actual return up to the exploratory action, corrected by the current
// estimate where the policy stops being followed; then the exploratory step
// starts a new trace. The task never ends, so a trace is also closed after
// `max_trace` steps (then s_t is simply the state reached). Multiple-visit
// C-Trace updates Q(s_i, a_i) with every R_i; first-visit only with the R_i
// of the first visit of each (s, a) in the trace. The updates of a trace go
// to the store as one batch, in visit order.
//
// 1-step Q-learning updates Q(s_t, a_t) with r_t + gamma max_a Q(s_{t+1}, a)
// after every step.

#ifndef CCBETA_SIM_LEARNERS_LEARNER_H_
#define CCBETA_SIM_LEARNERS_LEARNER_H_

#include <cstdint>
#include <random>
#include <vector>

#include "absl/status/statusor.h"
#include "sim/learners/q_store.h"

namespace ccbeta::learners {

enum class Algorithm { kCTraceMultipleVisit, kCTraceFirstVisit, kQLearning };

// "ctrace-mv", "ctrace-fv", "q1".
absl::StatusOr<Algorithm> ParseAlgorithm(absl::string_view name);

struct LearnOptions {
  Algorithm algorithm = Algorithm::kCTraceMultipleVisit;
  double gamma = 0.9;
  double epsilon = 0.1;  // probability of a uniformly random action
  int max_trace = 100;
  uint64_t seed = 1;     // exploration; the robot has its own seed
};

// One learner, one step at a time, so that the simulator and the robot
// bridge drive the very same code:
//
//   Learner learner(q, options);
//   int s = robot.State();
//   while (...) {
//     int a = *learner.Act(s);
//     double reward = ...;           // the robot does a
//     s = robot.State();
//     learner.Observe(reward, s);
//   }
//   learner.Finish(s);
class Learner {
 public:
  // `q` must outlive the learner.
  Learner(QStore& q, const LearnOptions& options);

  // The action to take in `state`: greedy, or with probability epsilon a
  // uniformly random one. An exploratory action first closes the trace
  // (one batch to the store).
  absl::StatusOr<int> Act(int state);
  // What the last action earned and where it led. C-Trace closes the trace
  // at `max_trace` steps; Q-learning updates here.
  absl::Status Observe(double reward, int next_state);
  // Closes the open trace, corrected at `state`: the policy stops being
  // followed (the robot is put in a safe state, say). The next Act starts
  // a new trace.
  absl::Status Interrupt(int state);
  // Interrupt, then wait until every update is durable in the store.
  absl::Status Finish(int state);

  int exploratory() const { return exploratory_; }  // non-greedy actions so far
  int batches() const { return batches_; }          // QStore::Update calls so far

 private:
  struct Visit {
    uint64_t key;
    double reward;
  };
  absl::Status CloseTrace(double correction);
  int Greedy(int state) const;

  QStore& q_;
  const LearnOptions options_;
  std::mt19937_64 rng_;
  std::vector<Visit> trace_;
  uint64_t last_key_ = 0;  // (state, action) of the last Act
  int exploratory_ = 0;
  int batches_ = 0;
};

}  // namespace ccbeta::learners

#endif  // CCBETA_SIM_LEARNERS_LEARNER_H_
