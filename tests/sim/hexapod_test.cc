// The simulated hexapod's invariants: servo limits, the reflexes, contact,
// the state boxes, determinism, and that walking beats standing.

#include "sim/hexapod/hexapod.h"

#include <set>
#include <tuple>

#include "gtest/gtest.h"

namespace ccbeta::hexapod {
namespace {

TEST(HexapodTest, ServosStayInRangeAndWithinTheirSpeed) {
  Hexapod h(1);
  std::mt19937_64 rng(2);
  for (int i = 0; i < 20000; ++i) {
    const Group a = h.group_a(), b = h.group_b();
    h.Step(static_cast<int>(rng() % kActions));
    for (const auto& [before, after] : {std::pair{a, h.group_a()}, std::pair{b, h.group_b()}}) {
      EXPECT_GE(after.alpha, -1.0);
      EXPECT_LE(after.alpha, 1.0);
      EXPECT_GE(after.beta, 0.0);
      EXPECT_LE(after.beta, 1.0);
      EXPECT_LE(std::abs(after.alpha - before.alpha), kSwingSpeed + 1e-12);
      EXPECT_LE(std::abs(after.beta - before.beta), kLiftSpeed + 1e-12);
    }
  }
}

TEST(HexapodTest, TheReflexes) {
  Hexapod h(3);
  // Triggered on the ground: lifts, no swing yet.
  h.Step(1);
  EXPECT_GT(h.group_a().beta, 0.0);
  EXPECT_EQ(h.group_a().alpha, 0.0);
  // Once lifted, triggered again: swings forward.
  while (h.group_a().beta <= kLifted) h.Step(1);
  const double alpha = h.group_a().alpha;
  h.Step(1);
  EXPECT_GT(h.group_a().alpha, alpha);
  // Untriggered and lifted: drops without swinging.
  const Group lifted = h.group_a();
  h.Step(3);
  EXPECT_LT(h.group_a().beta, lifted.beta);
  EXPECT_EQ(h.group_a().alpha, lifted.alpha);
  // Untriggered on the ground: sweeps backward.
  while (h.group_a().beta > kContact) h.Step(3);
  const double grounded = h.group_a().alpha;
  h.Step(3);
  EXPECT_LT(h.group_a().alpha, grounded);
}

TEST(HexapodTest, NoMotionWithoutGroundContact) {
  Hexapod h(4);
  for (int i = 0; i < 3; ++i) h.Step(0);  // both groups lift
  ASSERT_GT(h.group_a().beta, kContact);
  ASSERT_GT(h.group_b().beta, kContact);
  for (int i = 0; i < 20; ++i) {
    const StepResult r = h.Step(0);  // both up, swinging forward in the air
    EXPECT_EQ(r.dx, 0.0);
    EXPECT_EQ(r.dy, 0.0);
  }
}

TEST(HexapodTest, StateBoxesCoverExactly1024) {
  std::set<int> seen;
  for (int aa = 0; aa < 4; ++aa) {
    for (int ab = 0; ab < 4; ++ab) {
      for (int ba = 0; ba < 4; ++ba) {
        for (int bb = 0; bb < 4; ++bb) {
          for (int ta = 0; ta < 2; ++ta) {
            for (int tb = 0; tb < 2; ++tb) {
              const Group a{-1.0 + (aa + 0.5) / 2.0, (ab + 0.5) / 4.0};
              const Group b{-1.0 + (ba + 0.5) / 2.0, (bb + 0.5) / 4.0};
              const int s = StateIndex(a, b, ta, tb);
              EXPECT_GE(s, 0);
              EXPECT_LT(s, kStates);
              seen.insert(s);
            }
          }
        }
      }
    }
  }
  EXPECT_EQ(seen.size(), 1024u);
  // The ends of each range stay in range.
  EXPECT_EQ(StateIndex({1.0, 1.0}, {1.0, 1.0}, true, true), 1023);
  EXPECT_EQ(StateIndex({-1.0, 0.0}, {-1.0, 0.0}, false, false), 0);
}

TEST(HexapodTest, SameSeedSameWalk) {
  Hexapod a(7), b(7), c(8);
  double ra = 0, rb = 0, rc = 0;
  for (int i = 0; i < 1000; ++i) {
    ra += a.Step(i % 4).reward;
    rb += b.Step(i % 4).reward;
    rc += c.Step(i % 4).reward;
  }
  EXPECT_EQ(ra, rb);
  EXPECT_EQ(a.State(), b.State());
  EXPECT_NE(ra, rc);
}

TEST(HexapodTest, AHandWrittenTripodGaitBeatsStandingStill) {
  // Alternate the tripods every 11 steps: one lifts and swings forward while
  // the other drops and pushes back (the period of a full swing: 2-3 steps
  // to lift or drop, 8 to swing from -1 to +1).
  Hexapod walker(11), stander(11);
  double walked_reward = 0, stood_reward = 0;
  for (int i = 0; i < 2000; ++i) {
    walked_reward += walker.Step((i / 11) % 2 ? 2 : 1).reward;
    stood_reward += stander.Step(3).reward;
  }
  EXPECT_GT(walker.distance(), 1000.0);           // cm in 2,000 steps (12 minutes)
  EXPECT_LT(std::abs(stander.distance()), 20.0);  // sweeps back once, then stops
  // Standing still earns a negative reward: the noisy mouse always reads
  // some lateral motion, and lateral motion is penalised.
  EXPECT_LT(stood_reward, 0.0);
  EXPECT_GT(walked_reward, stood_reward + 500.0);
}

TEST(HexapodTest, Surfaces) {
  EXPECT_EQ(*ParseSurface("tile"), Surface::kTile);
  EXPECT_EQ(SurfaceName(Surface::kRough), "rough");
  EXPECT_EQ(ParseSurface("ice").status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(HexapodTest, SurfaceSchedules) {
  absl::StatusOr<std::vector<SurfaceChange>> s = ParseSurfaceSchedule("carpet,tile@500,rough@900");
  ASSERT_TRUE(s.ok()) << s.status();
  ASSERT_EQ(s->size(), 3u);
  EXPECT_EQ((*s)[1].from, 500);
  EXPECT_EQ((*s)[2].surface, Surface::kRough);
  EXPECT_EQ(ParseSurfaceSchedule("rough")->size(), 1u);
  for (const char* bad : {"", "tile@3", "carpet,tile", "carpet,tile@0", "carpet,tile@9,rough@9",
                          "carpet,ice@5", "carpet,tile@x"}) {
    EXPECT_EQ(ParseSurfaceSchedule(bad).status().code(), absl::StatusCode::kInvalidArgument)
        << bad;
  }
}

TEST(HexapodTest, TheSurfaceChangesOnScheduleAndTheMouseWithIt) {
  // Standing still, the mouse reads only its own noise: tile is quieter
  // than rough. The scheduled robot is step for step the one whose surface
  // is changed by hand at the same steps.
  Hexapod scheduled(5, *ParseSurfaceSchedule("tile,rough@1000"));
  Hexapod by_hand(5, Surface::kTile);
  double tile_noise = 0, rough_noise = 0;
  for (int i = 0; i < 2000; ++i) {
    if (i == 1000) by_hand.set_surface(Surface::kRough);
    const StepResult r = scheduled.Step(3);
    const StepResult h = by_hand.Step(3);
    ASSERT_EQ(r.mouse_dy, h.mouse_dy) << "step " << i;
    ASSERT_EQ(scheduled.surface(), i < 1000 ? Surface::kTile : Surface::kRough);
    (i < 1000 ? tile_noise : rough_noise) += r.mouse_dy * r.mouse_dy;
  }
  EXPECT_EQ(scheduled.steps(), 2000);
  EXPECT_GT(rough_noise, 4 * tile_noise);  // sd 0.6 against 0.15
}

// Driven by servo commands (the fake robot), the schedule follows the steps
// driven: it did not before, and ccbeta-fakebot --surface=carpet,rough@N
// stayed on carpet for ever.
TEST(HexapodTest, DrivenInFractionsTheSurfaceChangesOnSchedule) {
  Hexapod h(5, *ParseSurfaceSchedule("tile,rough@100,carpet@150"));
  for (int part = 0; part < 4 * 200; ++part) {
    const int step = part / 4;  // quarter steps: the surface this one was driven on
    h.Drive(h.group_a(), h.group_b(), 0.25);
    ASSERT_EQ(h.surface(), step < 100   ? Surface::kTile
                           : step < 150 ? Surface::kRough
                                        : Surface::kCarpet)
        << "part " << part;
    ASSERT_EQ(h.steps(), (part + 1) / 4);
  }
  // Whole steps, as the fake robot in lockstep drives them.
  Hexapod whole(5, *ParseSurfaceSchedule("tile,rough@3"));
  for (int step = 0; step < 6; ++step) {
    whole.Drive(whole.group_a(), whole.group_b(), 1.0);
    EXPECT_EQ(whole.surface(), step < 3 ? Surface::kTile : Surface::kRough) << step;
  }
}

}  // namespace
}  // namespace ccbeta::hexapod

namespace ccbeta::hexapod {
namespace {

TEST(HexapodTest, StepMovesEachGroupTowardItsReflexTarget) {
  Hexapod h(21);
  std::mt19937_64 rng(4);
  for (int i = 0; i < 5000; ++i) {
    const int action = static_cast<int>(rng() % kActions);
    const Group a = h.group_a(), b = h.group_b();
    const Group ta = ReflexTarget(a, action == 0 || action == 1);
    const Group tb = ReflexTarget(b, action == 0 || action == 2);
    h.Step(action);
    for (const auto& [before, target, after] :
         {std::tuple{a, ta, h.group_a()}, std::tuple{b, tb, h.group_b()}}) {
      // Never past the target, never away from it.
      EXPECT_LE(std::abs(target.alpha - after.alpha), std::abs(target.alpha - before.alpha) + 1e-12);
      EXPECT_LE(std::abs(target.beta - after.beta), std::abs(target.beta - before.beta) + 1e-12);
    }
  }
}

TEST(HexapodTest, DriveFollowsCommandsAtServoSpeedAndWalks) {
  // Commands as the bridge sends them: a tripod gait by reflex targets,
  // each held for a whole step but simulated in tenths of one.
  Hexapod h(8);
  double walked_reward = 0;
  for (int step = 0; step < 2000; ++step) {
    const bool a_turn = (step / 11) % 2 != 0;
    const Group ta = ReflexTarget(h.group_a(), a_turn);
    const Group tb = ReflexTarget(h.group_b(), !a_turn);
    // The reward of a step from what the mouse read over the whole step,
    // as the bridge takes it.
    double dx = 0, dy = 0;
    for (int part = 0; part < 10; ++part) {
      const Group a = h.group_a();
      const StepResult r = h.Drive(ta, tb, 0.1);
      dx += r.mouse_dx;
      dy += r.mouse_dy;
      EXPECT_LE(std::abs(h.group_a().alpha - a.alpha), kSwingSpeed * 0.1 + 1e-12);
      EXPECT_LE(std::abs(h.group_a().beta - a.beta), kLiftSpeed * 0.1 + 1e-12);
    }
    walked_reward += dx - std::abs(dy);
  }
  EXPECT_GT(h.distance(), 500.0);
  EXPECT_GT(walked_reward, 0.0);
  // Targets outside the servos' range are clamped.
  Hexapod c(9);
  for (int i = 0; i < 50; ++i) c.Drive({5.0, 7.0}, {-5.0, -7.0}, 1.0);
  EXPECT_EQ(c.group_a().alpha, 1.0);
  EXPECT_EQ(c.group_a().beta, 1.0);
  EXPECT_EQ(c.group_b().alpha, -1.0);
  EXPECT_EQ(c.group_b().beta, 0.0);
}

}  // namespace
}  // namespace ccbeta::hexapod
