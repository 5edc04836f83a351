// The hexapod as both its controller and its simulator know it, after the
// paper's "Stumpy" (Pendrith & Ryan 1997, "Experiment 3"): two tripod leg
// groups, A and B, each at a swing angle alpha (-1 fully back .. +1 fully
// forward) and a lift beta (0 on the ground .. 1 fully up); the paper's
// reflexes; and the learner's view of it, states and actions.
//
// The robot bridge (robot/bridge) drives a real robot with it; the
// simulator (sim/hexapod) adds the physics.

#ifndef CCBETA_ROBOT_HEXAPOD_MODEL_H_
#define CCBETA_ROBOT_HEXAPOD_MODEL_H_

namespace ccbeta::hexapod {

inline constexpr double kStepSeconds = 0.36;  // one control step; 10,000 steps ~ one hour
// The learner's view: alpha and beta of each group cut into 4 ranges each,
// and whether each group was triggered at the last step: 4^4 * 2^2 boxes.
inline constexpr int kStates = 1024;
// 0 trigger both groups, 1 A only, 2 B only, 3 neither.
inline constexpr int kActions = 4;

inline constexpr double kContact = 0.15;  // beta at or below: feet on the ground
inline constexpr double kLifted = 0.5;    // beta above: the group counts as lifted

struct Group {
  double alpha = 0.0;  // [-1, 1]
  double beta = 0.0;   // [0, 1]
};

// The paper's reflexes as servo targets, for a commander that sends
// positions (the robot bridge): a triggered group lifts (beta -> 1) and,
// once lifted, swings forward (alpha -> +1); an untriggered group drops
// (beta -> 0) if lifted and, once down, sweeps back (alpha -> -1). Step
// moves each group toward exactly this target.
Group ReflexTarget(const Group& now, bool triggered);

// The box of a configuration, 0..kStates-1: ((((qa_alpha * 4 + qa_beta) * 4
// + qb_alpha) * 4 + qb_beta) * 2 + triggered_a) * 2 + triggered_b, with each
// servo value cut into 4 equal ranges of its span.
int StateIndex(const Group& a, const Group& b, bool triggered_a, bool triggered_b);

}  // namespace ccbeta::hexapod

#endif  // CCBETA_ROBOT_HEXAPOD_MODEL_H_
