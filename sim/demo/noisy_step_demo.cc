// ccbeta-demo: a learner's view of the service. Streams the paper's noisy
// step (mean 0, then 1 from step 401, uniform noise of half-width 0.25)
// through the client library into two tables, one managed by ccBeta and one
// by a fixed beta of 0.1, and prints how each estimate and step size adapt
// around the change.
//
//   ccbeta-demo --target=unix:var/ccbetad.sock [--steps=1000] [--seed=1997]

#include <cstdio>
#include <random>
#include <string>
#include <vector>

#include "CLI/CLI.hpp"
#include "absl/synchronization/mutex.h"
#include "client/client.h"

namespace {

struct Step {
  double estimate = 0, beta = 0, cc = 0;
};

// The two tables, ccBeta's and a fixed beta of 0.1's, empty: made, or reset
// if an earlier run left updates in them.
bool CreateTables(ccbeta::Client* client) {
  ccbeta::v1::Table cc;
  cc.set_name("demo.ccbeta");
  cc.add_shape(1);
  cc.set_description("ccbeta-demo: the paper's noisy step under ccBeta");
  ccbeta::v1::Table fixed = cc;
  fixed.set_name("demo.fixed");
  fixed.mutable_rule()->mutable_fixed()->set_beta(0.1);
  fixed.set_description("ccbeta-demo: the same signal under a fixed beta of 0.1");
  for (ccbeta::v1::Table* t : {&cc, &fixed}) {
    absl::StatusOr<ccbeta::v1::Table> made = client->CreateTable(*t);
    if (!made.ok()) {
      std::fprintf(stderr, "ccbeta-demo: CreateTable %s: %s\n", t->name().c_str(),
                   made.status().ToString().c_str());
      return false;
    }
    if (made->total_updates() > 0) client->ResetTable(t->name()).IgnoreError();
  }
  return true;
}

// What a run saw: the returns sent, each table's result of each step.
struct Run {
  std::vector<double> returns;
  std::vector<Step> cc, fixed;
  uint64_t durable_seq = 0;
};

// Streams the noisy step into both tables, one batch per step and table (so
// each step's result comes back alone), and waits until all are durable.
bool StreamSignal(ccbeta::Client* client, const std::string& producer_id, int steps,
                  uint64_t seed, Run* run) {
  absl::Mutex mu;
  int failed = 0;
  ccbeta::UpdateStream::Options options;
  options.producer_id = producer_id;
  auto stream =
      ccbeta::UpdateStream::Open(client, options, [&](const ccbeta::UpdateStream::Result& r) {
        absl::MutexLock lock(&mu);
        if (!r.status.ok() || r.estimates.empty()) {
          ++failed;
          return;
        }
        (r.table == "demo.ccbeta" ? run->cc : run->fixed)
            .push_back({r.estimates[0], r.betas[0], r.ccs[0]});
      });
  if (!stream.ok()) {
    std::fprintf(stderr, "ccbeta-demo: %s\n", stream.status().ToString().c_str());
    return false;
  }
  std::mt19937_64 rng(seed);
  const uint64_t key = 0;
  for (int t = 1; t <= steps; ++t) {
    const double u = static_cast<double>(rng() >> 11) * 0x1.0p-53;
    const double z = (t > 400 ? 1.0 : 0.0) + (2 * u - 1) * 0.25;
    run->returns.push_back(z);
    if (!(*stream)->AddBatch("demo.ccbeta", {&key, 1}, {&z, 1}).ok() ||
        !(*stream)->AddBatch("demo.fixed", {&key, 1}, {&z, 1}).ok()) {
      std::fprintf(stderr, "ccbeta-demo: the update stream closed\n");
      return false;
    }
  }
  if (absl::Status s = (*stream)->Drain(absl::Seconds(60), /*durable=*/true); !s.ok()) {
    std::fprintf(stderr, "ccbeta-demo: %s\n", s.ToString().c_str());
    return false;
  }
  run->durable_seq = (*stream)->durable_seq();
  absl::MutexLock lock(&mu);
  if (failed > 0 || static_cast<int>(run->cc.size()) != steps ||
      static_cast<int>(run->fixed.size()) != steps) {
    std::fprintf(stderr, "ccbeta-demo: %d batches failed, %zu and %zu results\n", failed,
                 run->cc.size(), run->fixed.size());
    return false;
  }
  return true;
}

void Print(const Run& run, const std::string& target, const std::string& producer_id) {
  const int steps = static_cast<int>(run.returns.size());
  std::printf("The paper's noisy step through ccbetad (%s): mean 0, then 1 from step 401.\n",
              target.c_str());
  std::printf("%5s %8s | %9s %7s %7s | %9s\n", "step", "return", "ccBeta Q", "beta", "cc",
              "fixed Q");
  for (int t = 1; t <= steps; ++t) {
    const bool show = (t >= 396 && t <= 420) || t % 100 == 0 || t == 1 || t == 2;
    if (!show) continue;
    const Step& c = run.cc[t - 1];
    std::printf("%5d %8.4f | %9.4f %7.4f %7.4f | %9.4f\n", t, run.returns[t - 1], c.estimate,
                c.beta, c.cc, run.fixed[t - 1].estimate);
  }
  int cc_cross = 0, fixed_cross = 0;
  for (int t = 401; t <= steps && (cc_cross == 0 || fixed_cross == 0); ++t) {
    if (cc_cross == 0 && run.cc[t - 1].estimate >= 1.0) cc_cross = t - 400;
    if (fixed_cross == 0 && run.fixed[t - 1].estimate >= 1.0) fixed_cross = t - 400;
  }
  std::printf("steps to reach the new mean: ccBeta %d, fixed beta 0.1 %d (0: not within %d)\n",
              cc_cross, fixed_cross, steps - 400);
  std::printf("all %d steps durable: producer %s at seq %llu\n", steps, producer_id.c_str(),
              static_cast<unsigned long long>(run.durable_seq));
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"Stream a noisy step through ccbetad and watch ccBeta adapt"};
  std::string target = "127.0.0.1:50051";
  int steps = 1000;
  uint64_t seed = 1997;
  app.add_option("--target", target, "the server: host:port or unix:PATH")->capture_default_str();
  app.add_option("--steps", steps, "signal length")
      ->capture_default_str()
      ->check(CLI::Range(450, 1000000));
  app.add_option("--seed", seed, "noise seed")->capture_default_str();
  CLI11_PARSE(app, argc, argv);

  auto client = ccbeta::Client::Connect(target);
  if (!CreateTables(client.get())) return 1;
  const std::string producer_id = "ccbeta-demo/" + std::to_string(seed);
  Run run;
  if (!StreamSignal(client.get(), producer_id, steps, seed, &run)) return 1;
  Print(run, target, producer_id);
  return 0;
}
