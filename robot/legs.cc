#include "robot/legs.h"

#include <algorithm>
#include <cmath>

namespace ccbeta::robot {
namespace {

constexpr bool kInTripodA[6] = {true, false, true, false, true, false};  // L1 L2 L3 R1 R2 R3
constexpr double kSide[6] = {1, 1, 1, -1, -1, -1};

uint16_t Pulse(double us) {
  return static_cast<uint16_t>(std::clamp(std::lround(us), static_cast<long>(kMinPulse),
                                          static_cast<long>(kMaxPulse)));
}

}  // namespace

Positions PositionsFor(const hexapod::Group& a, const hexapod::Group& b) {
  Positions p;
  for (int leg = 0; leg < 6; ++leg) {
    const hexapod::Group& g = kInTripodA[leg] ? a : b;
    p[2 * leg] = Pulse(1500.0 + 500.0 * kSide[leg] * g.alpha);
    p[2 * leg + 1] = Pulse(1000.0 + 1000.0 * g.beta);
  }
  return p;
}

void GroupsFrom(const Positions& positions, hexapod::Group* a, hexapod::Group* b) {
  *a = hexapod::Group{0.0, 0.0};
  *b = hexapod::Group{0.0, 0.0};
  for (int leg = 0; leg < 6; ++leg) {
    hexapod::Group& g = kInTripodA[leg] ? *a : *b;
    g.alpha += (positions[2 * leg] - 1500.0) / 500.0 * kSide[leg] / 3.0;
    g.beta += (positions[2 * leg + 1] - 1000.0) / 1000.0 / 3.0;
  }
  for (hexapod::Group* g : {a, b}) {
    g->alpha = std::clamp(g->alpha, -1.0, 1.0);
    g->beta = std::clamp(g->beta, 0.0, 1.0);
  }
}

}  // namespace ccbeta::robot
