// Tabular Q-learning on a chain of 10 states through ccbetad: the agent
// starts at 0, steps left or right, and earns 1 on reaching state 9. The
// Q-table lives in the server under ccBeta; each step is one lockstep
// Apply, whose reply carries the new estimate, so the agent keeps an exact
// mirror of its table without reading it back. The same program is in
// client/python/examples/qlearning.py and client/node/examples/qlearning.js.
//
//   build/client/ccbeta-example-qlearning unix:var/ccbetad.sock [EPISODES] [SEED]
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <memory>
#include <string>
#include <vector>

#include "client/client.h"

namespace {

constexpr int kStates = 10, kActions = 2, kGoal = kStates - 1;  // actions: 0 left, 1 right
constexpr double kGamma = 0.9, kEpsilon = 0.1;

// The examples' shared generator: the same run for the same seed in every language.
class XorShift32 {
 public:
  explicit XorShift32(uint32_t seed) : state_(seed == 0 ? 1 : seed) {}
  double Random() {
    state_ ^= state_ << 13;
    state_ ^= state_ >> 17;
    state_ ^= state_ << 5;
    return state_ / 4294967296.0;
  }

 private:
  uint32_t state_;
};

int Fail(const char* what, const absl::Status& status) {
  std::fprintf(stderr, "qlearning: %s: %s\n", what, status.ToString().c_str());
  return 1;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2 || argc > 4) {
    std::fprintf(stderr, "usage: %s TARGET [EPISODES] [SEED]\n", argv[0]);
    return 2;
  }
  const int episodes = argc > 2 ? std::atoi(argv[2]) : 300;
  const uint32_t seed = argc > 3 ? static_cast<uint32_t>(std::atol(argv[3])) : 1997;
  XorShift32 rng(seed);
  std::unique_ptr<ccbeta::Client> client = ccbeta::Client::Connect(argv[1]);

  ccbeta::v1::Table spec;  // no rule set: ccBeta with the paper's parameters
  spec.set_name("cpp.chain");
  spec.add_shape(kStates);
  spec.add_shape(kActions);
  spec.set_description("c++ example: Q-learning on a chain");
  if (auto t = client->CreateTable(spec); !t.ok()) return Fail("create", t.status());
  if (auto t = client->ResetTable("cpp.chain"); !t.ok()) return Fail("reset", t.status());
  std::vector<uint64_t> all(kStates * kActions);
  for (size_t k = 0; k < all.size(); ++k) all[k] = k;
  auto entries = client->Lookup("cpp.chain", all);
  if (!entries.ok()) return Fail("lookup", entries.status());
  std::vector<double> q;
  for (const ccbeta::v1::Entry& e : *entries) q.push_back(e.estimate());

  ccbeta::LockstepStream::Options options;
  options.producer_id = "cpp-example/" + std::to_string(seed);
  auto table = ccbeta::LockstepStream::Open(client.get(), options);
  if (!table.ok()) return Fail("open", table.status());
  auto greedy = [&](int s) {
    const double left = q[s * kActions], right = q[s * kActions + 1];
    if (left == right) return rng.Random() < 0.5 ? 0 : 1;
    return right > left ? 1 : 0;
  };
  int steps = 0;
  for (int episode = 0; episode < episodes; ++episode) {
    for (int s = 0, t = 0; t < 100 && s != kGoal; ++t, ++steps) {
      int a;
      if (rng.Random() < kEpsilon) {
        a = rng.Random() < 0.5 ? 0 : 1;
      } else {
        a = greedy(s);
      }
      const int next = std::clamp(s + (a == 1 ? 1 : -1), 0, kGoal);
      const double target =
          next == kGoal ? 1.0 : kGamma * std::max(q[next * kActions], q[next * kActions + 1]);
      const uint64_t key = s * kActions + a;
      auto r = (*table)->Apply("cpp.chain", {key}, {target});
      if (!r.ok()) return Fail("apply", r.status());
      q[key] = r->estimates[0];
      s = next;
    }
  }
  if (absl::Status s = (*table)->Sync(); !s.ok()) return Fail("sync", s);

  std::string policy;
  for (int s = 0; s < kGoal; ++s) policy += q[s * kActions + 1] > q[s * kActions] ? '>' : '<';
  int s = 0, walk = 0;
  for (; s != kGoal && walk < 100; ++walk) {
    s = std::max(0, s + (q[s * kActions + 1] > q[s * kActions] ? 1 : -1));
  }
  std::printf("%d episodes, %d updates\n", episodes, steps);
  std::printf("V(0) = %.4f (exactly %.4f when learned)\n", std::max(q[0], q[1]),
              std::pow(kGamma, kGoal - 1));
  std::printf("greedy policy: %s, %d steps to the goal\n", policy.c_str(), walk);
  return 0;
}
