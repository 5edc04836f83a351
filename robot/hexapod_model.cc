#include "robot/hexapod_model.h"

#include <algorithm>
#include <cmath>

namespace ccbeta::hexapod {
namespace {

int Quantise(double value, double low, double high) {
  const int q = static_cast<int>(std::floor((value - low) / (high - low) * 4.0));
  return std::clamp(q, 0, 3);
}

}  // namespace

Group ReflexTarget(const Group& now, bool triggered) {
  Group target = now;
  if (triggered) {
    target.beta = 1.0;
    if (now.beta > kLifted) target.alpha = 1.0;
  } else if (now.beta > kContact) {
    target.beta = 0.0;
  } else {
    target.alpha = -1.0;
  }
  return target;
}

int StateIndex(const Group& a, const Group& b, bool triggered_a, bool triggered_b) {
  int index = Quantise(a.alpha, -1.0, 1.0);
  index = index * 4 + Quantise(a.beta, 0.0, 1.0);
  index = index * 4 + Quantise(b.alpha, -1.0, 1.0);
  index = index * 4 + Quantise(b.beta, 0.0, 1.0);
  index = index * 2 + (triggered_a ? 1 : 0);
  index = index * 2 + (triggered_b ? 1 : 0);
  return index;
}

}  // namespace ccbeta::hexapod
