// The hexapod learners: they learn to walk, and the in-process and ccbetad
// back ends of their Q-table give bit-identical learning.

#include "sim/learners/learner.h"

#include <unistd.h>

#include <filesystem>
#include <numeric>

#include "gtest/gtest.h"
#include "server/ccbeta_server.h"
#include "sim/hexapod/learn.h"
#include "sim/learners/rule_names.h"

namespace ccbeta::learners {
namespace {

namespace fs = std::filesystem;

double Mean(const std::vector<double>& v, size_t from, size_t to) {
  return std::accumulate(v.begin() + from, v.begin() + to, 0.0) / static_cast<double>(to - from);
}

TEST(LearnerTest, CTraceLearnsToWalkFasterThanARandomPolicy) {
  hexapod::Hexapod random_robot(1);
  std::mt19937_64 rng(5);
  double random_speed = 0;
  for (int i = 0; i < 1000; ++i) {
    random_speed += random_robot.Step(static_cast<int>(rng() % 4)).dx / hexapod::kStepSeconds;
  }
  random_speed /= 1000;
  for (Algorithm algorithm : {Algorithm::kCTraceMultipleVisit, Algorithm::kCTraceFirstVisit}) {
    auto q = *LocalQStore::Create(hexapod::kStates, hexapod::kActions, *CcBetaRule::Create({}));
    hexapod::Hexapod robot(1);
    LearnOptions o;
    o.algorithm = algorithm;
    absl::StatusOr<LearnResult> r = Learn(robot, *q, o, 5000);
    ASSERT_TRUE(r.ok()) << r.status();
    const double late = Mean(r->speed, 4000, 5000);
    EXPECT_GT(late, 1.5 * random_speed) << static_cast<int>(algorithm);
    EXPECT_GT(late, Mean(r->speed, 0, 1000)) << static_cast<int>(algorithm);
    EXPECT_GT(r->exploratory, 0);
  }
}

// Learns `steps` steps with `rule` in process and through the server, and
// expects the same rewards and the same Q-table, bit for bit.
void ExpectSameLearning(Client* client, const RuleChoice& rule, Algorithm algorithm, int steps,
                        const std::string& table) {
  LearnOptions o;
  o.algorithm = algorithm;
  o.seed = 9;
  auto local = *LocalQStore::Create(hexapod::kStates, hexapod::kActions, rule.rule);
  hexapod::Hexapod robot_a(3);
  absl::StatusOr<LearnResult> in_process = Learn(robot_a, *local, o, steps);
  ASSERT_TRUE(in_process.ok());

  auto remote = RemoteQStore::Create(client, table, hexapod::kStates, hexapod::kActions,
                                     rule.wire, "learner-test");
  ASSERT_TRUE(remote.ok()) << remote.status();
  hexapod::Hexapod robot_b(3);
  absl::StatusOr<LearnResult> served = Learn(robot_b, **remote, o, steps);
  ASSERT_TRUE(served.ok()) << served.status();

  EXPECT_EQ(in_process->reward, served->reward) << static_cast<int>(algorithm);
  EXPECT_EQ(in_process->speed, served->speed);
  int different = 0;
  for (int s = 0; s < hexapod::kStates; ++s) {
    for (int a = 0; a < hexapod::kActions; ++a) {
      different += local->Get(s, a) != (*remote)->Get(s, a);
    }
  }
  EXPECT_EQ(different, 0);
  // And the server's own table agrees with what the learner mirrored.
  std::vector<uint64_t> keys(hexapod::kStates * hexapod::kActions);
  std::iota(keys.begin(), keys.end(), 0);
  absl::StatusOr<std::vector<v1::Entry>> entries = client->Lookup(table, keys);
  ASSERT_TRUE(entries.ok());
  for (uint64_t k : keys) {
    ASSERT_EQ((*entries)[k].estimate(), local->Get(static_cast<int>(k / 4), static_cast<int>(k % 4)))
        << k;
  }
}

TEST(LearnerTest, InProcessAndServerBackEndsLearnBitForBit) {
  const fs::path dir = fs::path(::testing::TempDir()) / ("learn_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  ServerOptions options;
  options.listen = "unix:" + (dir / "sock").string();
  options.db = (dir / "ccbeta.db").string();
  auto server = CcbetaServer::Start(options);
  ASSERT_TRUE(server.ok()) << server.status();
  auto client = Client::Connect(options.listen);

  for (Algorithm algorithm : {Algorithm::kCTraceMultipleVisit, Algorithm::kCTraceFirstVisit,
                              Algorithm::kQLearning}) {
    const int steps = algorithm == Algorithm::kQLearning ? 300 : 1500;
    ExpectSameLearning(client.get(), *ParseRule("ccbeta"), algorithm, steps, "hexapod.q");
  }
  // Other rules by name: the wire leaves their parameters unset, and the
  // server must read that as the core's defaults.
  for (const char* name : {"ccpersist", "osa", "autostep"}) {
    ExpectSameLearning(client.get(), *ParseRule(name), Algorithm::kCTraceFirstVisit, 800,
                       std::string("hexapod.") + name);
  }
  client.reset();
  ASSERT_TRUE((*server)->Shutdown().ok());
  fs::remove_all(dir);
}

TEST(LearnerTest, ParseAlgorithm) {
  EXPECT_EQ(*ParseAlgorithm("ctrace-fv"), Algorithm::kCTraceFirstVisit);
  EXPECT_EQ(ParseAlgorithm("sarsa").status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(LearnerTest, ParseRuleKnowsEveryRule) {
  EXPECT_EQ(RuleName(ParseRule("ccpersist")->rule), "ccpersist");
  EXPECT_TRUE(ParseRule("ccpersist")->wire.has_ccpersist());
  EXPECT_EQ(RuleName(ParseRule("fixed-0.2")->rule), "fixed");
  absl::Status bad = ParseRule("nosuch").status();
  EXPECT_EQ(bad.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(bad.message().find("ccpersist"), absl::string_view::npos) << bad.message();
}

}  // namespace
}  // namespace ccbeta::learners
