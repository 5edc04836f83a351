#include "sim/hexapod/hexapod.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"

namespace ccbeta::hexapod {
namespace {

struct MouseModel {
  double gain;   // reading per cm moved
  double noise;  // sd of additive noise, cm
};

MouseModel Mouse(Surface s) {
  switch (s) {
    case Surface::kTile:
      return {1.0, 0.15};
    case Surface::kRough:
      return {0.7, 0.6};
    case Surface::kCarpet:
    default:
      return {0.9, 0.3};
  }
}

constexpr double kDropProbability = 0.03;   // the ball loses the surface: reads 0
constexpr double kSpikeProbability = 0.005; // a jolt: a large false reading
constexpr double kSpike = 8.0;              // cm

}  // namespace

absl::StatusOr<Surface> ParseSurface(absl::string_view name) {
  if (name == "carpet") return Surface::kCarpet;
  if (name == "tile") return Surface::kTile;
  if (name == "rough") return Surface::kRough;
  return absl::InvalidArgumentError(
      absl::StrCat("surface must be carpet, tile or rough, got \"", name, "\""));
}

absl::string_view SurfaceName(Surface surface) {
  switch (surface) {
    case Surface::kTile:
      return "tile";
    case Surface::kRough:
      return "rough";
    case Surface::kCarpet:
    default:
      return "carpet";
  }
}

absl::StatusOr<std::vector<SurfaceChange>> ParseSurfaceSchedule(absl::string_view spec) {
  std::vector<SurfaceChange> schedule;
  for (absl::string_view part : absl::StrSplit(spec, ',')) {
    SurfaceChange change;
    std::pair<absl::string_view, absl::string_view> name_step = absl::StrSplit(part, '@');
    absl::StatusOr<Surface> surface = ParseSurface(name_step.first);
    if (!surface.ok()) return surface.status();
    change.surface = *surface;
    if (schedule.empty()) {
      if (!name_step.second.empty()) {
        return absl::InvalidArgumentError(absl::StrCat(
            "the first surface holds from step 0; drop \"@", name_step.second, "\""));
      }
    } else if (!absl::SimpleAtoi(name_step.second, &change.from) ||
               change.from <= schedule.back().from) {
      return absl::InvalidArgumentError(absl::StrCat(
          "surface change \"", part, "\" needs a step after ", schedule.back().from,
          ", as in tile@5000"));
    }
    schedule.push_back(change);
  }
  return schedule;
}

Hexapod::Hexapod(uint64_t seed, Surface surface) : rng_(seed), surface_(surface) {}

Hexapod::Hexapod(uint64_t seed, std::vector<SurfaceChange> schedule)
    : rng_(seed),
      surface_(schedule.empty() ? Surface::kCarpet : schedule.front().surface),
      schedule_(std::move(schedule)),
      next_change_(1) {}

// A standard normal from two 53-bit uniforms (Box-Muller), so the sequence
// does not depend on the standard library's distributions.
double Hexapod::Noise(double sd) {
  const double u1 = (static_cast<double>(rng_() >> 11) + 0.5) * 0x1.0p-53;
  const double u2 = static_cast<double>(rng_() >> 11) * 0x1.0p-53;
  return sd * std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * M_PI * u2);
}

double Hexapod::Reflex(Group& g, bool triggered) {
  // A servo never exceeds its speed; actuator noise only slows it.
  auto move = [this](double speed) {
    return speed * std::clamp(1.0 - std::abs(Noise(kActuatorNoise * 5.0)), 0.8, 1.0);
  };
  const double alpha_before = g.alpha;
  if (triggered) {
    const bool lifted = g.beta > kLifted;
    g.beta = std::min(1.0, g.beta + move(kLiftSpeed));
    if (lifted) g.alpha = std::min(1.0, g.alpha + move(kSwingSpeed));
  } else if (g.beta > kContact) {
    g.beta = std::max(0.0, g.beta - move(kLiftSpeed));
  } else {
    g.alpha = std::max(-1.0, g.alpha - move(kSwingSpeed));
  }
  return g.alpha - alpha_before;
}

StepResult Hexapod::Step(int action) {
  if (next_change_ < schedule_.size() && schedule_[next_change_].from == steps_) {
    surface_ = schedule_[next_change_++].surface;
  }
  ++steps_;
  const bool trigger_a = action == 0 || action == 1;
  const bool trigger_b = action == 0 || action == 2;
  // Which feet carry the body during this step's sweep.
  const bool down_a = a_.beta <= kContact;
  const bool down_b = b_.beta <= kContact;
  const double da = Reflex(a_, trigger_a);
  const double db = Reflex(b_, trigger_b);
  triggered_a_ = trigger_a;
  triggered_b_ = trigger_b;
  return Move(down_a, down_b, da, db, 1.0);
}

void Hexapod::Servo(double& value, double target, double speed, double fraction) {
  const double delta = target - value;
  if (delta == 0.0) return;
  const double most =
      speed * fraction * std::clamp(1.0 - std::abs(Noise(kActuatorNoise * 5.0)), 0.8, 1.0);
  value += std::clamp(delta, -most, most);
}

StepResult Hexapod::Drive(const Group& target_a, const Group& target_b, double fraction) {
  // The surface under the step this interval starts in (fractions that sum
  // to a whole step land on it, up to rounding).
  const int step = static_cast<int>(driven_ + 1e-9);
  while (next_change_ < schedule_.size() && schedule_[next_change_].from <= step) {
    surface_ = schedule_[next_change_++].surface;
  }
  driven_ += fraction;
  steps_ = static_cast<int>(driven_ + 1e-9);
  const bool down_a = a_.beta <= kContact;
  const bool down_b = b_.beta <= kContact;
  const double alpha_a = a_.alpha, alpha_b = b_.alpha;
  for (auto [g, t] : {std::pair{&a_, &target_a}, std::pair{&b_, &target_b}}) {
    Servo(g->beta, std::clamp(t->beta, 0.0, 1.0), kLiftSpeed, fraction);
    Servo(g->alpha, std::clamp(t->alpha, -1.0, 1.0), kSwingSpeed, fraction);
  }
  return Move(down_a, down_b, a_.alpha - alpha_a, b_.alpha - alpha_b, fraction);
}

StepResult Hexapod::Move(bool down_a, bool down_b, double da, double db, double fraction) {
  StepResult r;
  const double scale = std::sqrt(fraction);  // noise sd over a shorter interval
  if (down_a && down_b) {
    // Feet sweeping back push the body forward; two groups that sweep
    // differently fight each other: drag, and slip sideways.
    const double difference = std::abs(da - db);
    const double push = -(da + db) / 2.0 * kStrideGain;
    const double drag = kDragGain * difference * kStrideGain;
    r.dx = push > 0 ? std::max(0.0, push - drag) : std::min(0.0, push + drag);
    r.dy = Noise(kSlipGain * difference) + Noise(kWobble * scale);
  } else if (down_a || down_b) {
    r.dx = -(down_a ? da : db) * kStrideGain;
    r.dy = Noise(kWobble * scale);
  }  // else: no support, the body sags and makes no progress
  distance_ += r.dx;

  const MouseModel mouse = Mouse(surface_);
  r.mouse_dx = mouse.gain * r.dx + Noise(mouse.noise * scale);
  r.mouse_dy = mouse.gain * r.dy + Noise(mouse.noise * scale);
  const double u = static_cast<double>(rng_() >> 11) * 0x1.0p-53;
  if (u < kDropProbability * fraction) {
    r.mouse_dx = r.mouse_dy = 0.0;
  } else if (u < (kDropProbability + kSpikeProbability) * fraction) {
    r.mouse_dx += (rng_() >> 63) ? kSpike : -kSpike;
  }
  r.reward = r.mouse_dx - std::abs(r.mouse_dy);
  return r;
}

int Hexapod::State() const { return StateIndex(a_, b_, triggered_a_, triggered_b_); }

}  // namespace ccbeta::hexapod
