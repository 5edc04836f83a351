// The learners of sim/learners on the simulated hexapod: a whole run of
// control steps, learning as it goes.

#ifndef CCBETA_SIM_HEXAPOD_LEARN_H_
#define CCBETA_SIM_HEXAPOD_LEARN_H_

#include <functional>
#include <vector>

#include "absl/status/statusor.h"
#include "sim/hexapod/hexapod.h"
#include "sim/learners/learner.h"
#include "sim/learners/q_store.h"

namespace ccbeta::learners {

struct LearnResult {
  std::vector<double> speed;   // true forward speed at each step, cm/s
  std::vector<double> reward;  // the reward the learner received
  int exploratory = 0;         // non-greedy actions taken
  int batches = 0;             // QStore::Update calls (round trips through ccbetad)
};

// Runs `steps` control steps of `robot` under `options`, learning into `q`,
// and returns once every update is durable in `q`.
// `progress(step)` is called every 100 steps when given.
absl::StatusOr<LearnResult> Learn(hexapod::Hexapod& robot, QStore& q, const LearnOptions& options,
                                  int steps, const std::function<void(int)>& progress = {});

}  // namespace ccbeta::learners

#endif  // CCBETA_SIM_HEXAPOD_LEARN_H_
