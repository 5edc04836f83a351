#include "sim/learners/learner.h"

#include <random>
#include <unordered_set>

#include "absl/strings/str_cat.h"

namespace ccbeta::learners {
namespace {

struct Visit {
  uint64_t key;
  double reward;
};

// The batch that closes a trace (see the header): returns computed backward
// from the correction, sent in visit order.
absl::Status CloseTrace(std::vector<Visit>& trace, double correction, double gamma,
                        bool first_visit, QStore& q, int& batches) {
  if (trace.empty()) return absl::OkStatus();
  ++batches;
  std::vector<double> returns(trace.size());
  double g = correction;
  for (size_t i = trace.size(); i-- > 0;) {
    g = trace[i].reward + gamma * g;
    returns[i] = g;
  }
  std::vector<uint64_t> keys;
  std::vector<double> values;
  std::unordered_set<uint64_t> seen;
  for (size_t i = 0; i < trace.size(); ++i) {
    if (first_visit && !seen.insert(trace[i].key).second) continue;
    keys.push_back(trace[i].key);
    values.push_back(returns[i]);
  }
  trace.clear();
  return q.Update(keys, values);
}

int Greedy(const QStore& q, int state) {
  int best = 0;
  for (int a = 1; a < q.actions(); ++a) {
    if (q.Get(state, a) > q.Get(state, best)) best = a;  // ties: the lowest action
  }
  return best;
}

}  // namespace

absl::StatusOr<Algorithm> ParseAlgorithm(absl::string_view name) {
  if (name == "ctrace-mv") return Algorithm::kCTraceMultipleVisit;
  if (name == "ctrace-fv") return Algorithm::kCTraceFirstVisit;
  if (name == "q1") return Algorithm::kQLearning;
  return absl::InvalidArgumentError(
      absl::StrCat("learner must be ctrace-mv, ctrace-fv or q1, got \"", name, "\""));
}

absl::StatusOr<LearnResult> Learn(hexapod::Hexapod& robot, QStore& q, const LearnOptions& o,
                                  int steps, const std::function<void(int)>& progress) {
  std::mt19937_64 rng(o.seed);
  auto uniform = [&rng] { return static_cast<double>(rng() >> 11) * 0x1.0p-53; };
  const bool ctrace = o.algorithm != Algorithm::kQLearning;
  const bool first_visit = o.algorithm == Algorithm::kCTraceFirstVisit;
  LearnResult result;
  result.speed.reserve(static_cast<size_t>(steps));
  result.reward.reserve(static_cast<size_t>(steps));
  std::vector<Visit> trace;
  int s = robot.State();
  for (int t = 0; t < steps; ++t) {
    const int greedy = Greedy(q, s);
    int a = greedy;
    if (uniform() < o.epsilon) a = static_cast<int>(rng() % static_cast<uint64_t>(q.actions()));
    if (a != greedy) {
      ++result.exploratory;
      // The policy stops being followed here: close the trace at s.
      if (ctrace) {
        if (absl::Status st = CloseTrace(trace, q.Max(s), o.gamma, first_visit, q, result.batches); !st.ok()) {
          return st;
        }
      }
    }
    const hexapod::StepResult step = robot.Step(a);
    const int next = robot.State();
    const uint64_t key = static_cast<uint64_t>(s) * q.actions() + a;
    if (ctrace) {
      trace.push_back({key, step.reward});
      if (static_cast<int>(trace.size()) >= o.max_trace) {
        if (absl::Status st = CloseTrace(trace, q.Max(next), o.gamma, first_visit, q, result.batches); !st.ok()) {
          return st;
        }
      }
    } else {
      const double target = step.reward + o.gamma * q.Max(next);
      ++result.batches;
      if (absl::Status st = q.Update({&key, 1}, {&target, 1}); !st.ok()) return st;
    }
    result.speed.push_back(step.dx / hexapod::kStepSeconds);
    result.reward.push_back(step.reward);
    s = next;
    if (progress && (t + 1) % 100 == 0) progress(t + 1);
  }
  if (ctrace) {
    if (absl::Status st = CloseTrace(trace, q.Max(s), o.gamma, first_visit, q, result.batches); !st.ok()) {
      return st;
    }
  }
  if (absl::Status st = q.Sync(); !st.ok()) return st;
  return result;
}

}  // namespace ccbeta::learners
