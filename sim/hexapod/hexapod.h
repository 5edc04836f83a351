// A simulated six-legged walker after the paper's "Stumpy" (Pendrith & Ryan
// 1997, section "Experiment 3"): two tripod leg groups, A and B, each driven
// by two hobby servos, alpha (swing: -1 fully back .. +1 fully forward) and
// beta (lift: 0 on the ground .. 1 fully up), and a PC mouse dragged behind
// as the only motion sensor.
//
// The model, one control step (kStepSeconds of simulated time) at a time:
//  - Reflexes, the paper's: a triggered group lifts if it is on the ground
//    and swings forward once lifted; an untriggered group drops if lifted
//    and sweeps backward once on the ground. Each servo moves at most its
//    speed per step, plus actuator noise, and stays in its range.
//  - Body motion comes from feet on the ground (beta <= kContact). One group
//    down: the body moves forward by the distance its feet sweep back (times
//    kStrideGain), with a small lateral wobble. Both groups down: the body
//    follows their mean sweep, but the difference between the two sweeps
//    drags (slows it) and slips sideways. No group down: the body sags and
//    makes no progress.
//  - The mouse reads forward and lateral motion with a surface-dependent
//    gain and noise, drops a reading now and then (reads 0), and rarely
//    spikes. The surface can follow a schedule over the run.
//  - The learner sees only the paper's state: alpha and beta of each group
//    cut into 4 ranges each, and whether each group was triggered at the
//    last step: 4^4 * 2^2 = 1024 boxes. Actions: 0 both, 1 A only, 2 B only,
//    3 neither. Reward: measured forward motion minus measured lateral
//    motion (backward motion is negative forward motion).
//
// Deterministic for a given seed. Not thread-safe; one per learner.

#ifndef CCBETA_SIM_HEXAPOD_HEXAPOD_H_
#define CCBETA_SIM_HEXAPOD_HEXAPOD_H_

#include <cstdint>
#include <random>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "robot/hexapod_model.h"

namespace ccbeta::hexapod {


// Servo and body constants (servo units per step; body motion in cm).
inline constexpr double kSwingSpeed = 0.25;   // alpha per step
inline constexpr double kLiftSpeed = 0.35;    // beta per step
inline constexpr double kActuatorNoise = 0.02;
inline constexpr double kStrideGain = 4.0;    // cm of body motion per unit of alpha swept
inline constexpr double kDragGain = 0.6;      // fraction of the sweep difference lost to drag
inline constexpr double kSlipGain = 2.0;      // cm of lateral slip per unit of difference
inline constexpr double kWobble = 0.15;       // cm, lateral wobble on one tripod

enum class Surface { kCarpet, kTile, kRough };

// "carpet", "tile" or "rough"; InvalidArgument otherwise.
absl::StatusOr<Surface> ParseSurface(absl::string_view name);
absl::string_view SurfaceName(Surface surface);

// The ground under the robot over a run: `surface` from step `from` on.
struct SurfaceChange {
  int from = 0;
  Surface surface = Surface::kCarpet;
};

// "carpet", or a schedule such as "carpet,tile@5000,rough@8000": the first
// surface from step 0, then each one from its step on. Steps must increase.
// InvalidArgument naming the bad part otherwise.
absl::StatusOr<std::vector<SurfaceChange>> ParseSurfaceSchedule(absl::string_view spec);

struct StepResult {
  double dx = 0.0, dy = 0.0;                // true body motion this step, cm
  double mouse_dx = 0.0, mouse_dy = 0.0;    // what the mouse read
  double reward = 0.0;
};

class Hexapod {
 public:
  explicit Hexapod(uint64_t seed, Surface surface = Surface::kCarpet);
  // Starts on schedule[0] (which must start at step 0) and changes the
  // surface at each later entry's step.
  Hexapod(uint64_t seed, std::vector<SurfaceChange> schedule);

  // Applies action 0..3 (0 both, 1 A only, 2 B only, 3 neither) for one step.
  StepResult Step(int action);

  // The same physics driven by servo commands instead of reflexes, for
  // `fraction` of a control step (a robot simulated in real time, such as
  // the fake robot behind the bridge): each servo moves toward its target
  // by at most its speed times `fraction` (actuator noise only slows it),
  // then the body and the mouse move as in Step, the mouse's noise and its
  // dropped and spiked readings scaled to the shorter interval. Targets are
  // clamped to the servos' ranges. Steps (and so the surface schedule)
  // advance with the fractions driven: a step's worth of them is one step.
  StepResult Drive(const Group& target_a, const Group& target_b, double fraction);

  // The learner's view, 0..kStates-1 (StateIndex of the groups and triggers).
  int State() const;

  void set_surface(Surface surface) { surface_ = surface; }
  Surface surface() const { return surface_; }
  int steps() const { return steps_; }  // steps taken so far
  const Group& group_a() const { return a_; }
  const Group& group_b() const { return b_; }
  double distance() const { return distance_; }  // true forward travel so far, cm

 private:
  // The reflexes for one group; returns how far its alpha moved.
  double Reflex(Group& g, bool triggered);
  // Moves one servo toward `target` for `fraction` of a step.
  void Servo(double& value, double target, double speed, double fraction);
  // Body and mouse motion for a step (or `fraction` of one) in which the
  // groups, down or not at its start, swept their alphas by da and db.
  StepResult Move(bool down_a, bool down_b, double da, double db, double fraction);
  double Noise(double sd);

  std::mt19937_64 rng_;
  Surface surface_;
  std::vector<SurfaceChange> schedule_;  // changes still to come, in order
  size_t next_change_ = 0;
  int steps_ = 0;
  double driven_ = 0.0;  // steps driven by Drive, in fractions
  Group a_, b_;
  bool triggered_a_ = false, triggered_b_ = false;
  double distance_ = 0.0;
};

}  // namespace ccbeta::hexapod

#endif  // CCBETA_SIM_HEXAPOD_HEXAPOD_H_
