#include "sim/hexapod/learn.h"

namespace ccbeta::learners {

absl::StatusOr<LearnResult> Learn(hexapod::Hexapod& robot, QStore& q, const LearnOptions& o,
                                  int steps, const std::function<void(int)>& progress) {
  Learner learner(q, o);
  LearnResult result;
  result.speed.reserve(static_cast<size_t>(steps));
  result.reward.reserve(static_cast<size_t>(steps));
  int s = robot.State();
  for (int t = 0; t < steps; ++t) {
    absl::StatusOr<int> a = learner.Act(s);
    if (!a.ok()) return a.status();
    const hexapod::StepResult step = robot.Step(*a);
    s = robot.State();
    if (absl::Status st = learner.Observe(step.reward, s); !st.ok()) return st;
    result.speed.push_back(step.dx / hexapod::kStepSeconds);
    result.reward.push_back(step.reward);
    if (progress && (t + 1) % 100 == 0) progress(t + 1);
  }
  if (absl::Status st = learner.Finish(s); !st.ok()) return st;
  result.exploratory = learner.exploratory();
  result.batches = learner.batches();
  return result;
}

}  // namespace ccbeta::learners
