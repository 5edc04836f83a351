#include "sim/learners/learner.h"

#include <random>
#include <unordered_set>

#include "absl/strings/str_cat.h"

namespace ccbeta::learners {

absl::StatusOr<Algorithm> ParseAlgorithm(absl::string_view name) {
  if (name == "ctrace-mv") return Algorithm::kCTraceMultipleVisit;
  if (name == "ctrace-fv") return Algorithm::kCTraceFirstVisit;
  if (name == "q1") return Algorithm::kQLearning;
  return absl::InvalidArgumentError(
      absl::StrCat("learner must be ctrace-mv, ctrace-fv or q1, got \"", name, "\""));
}

Learner::Learner(QStore& q, const LearnOptions& options)
    : q_(q), options_(options), rng_(options.seed) {}

int Learner::Greedy(int state) const {
  int best = 0;
  for (int a = 1; a < q_.actions(); ++a) {
    if (q_.Get(state, a) > q_.Get(state, best)) best = a;  // ties: the lowest action
  }
  return best;
}

// The batch that closes a trace (see the header): returns computed backward
// from the correction, sent in visit order.
absl::Status Learner::CloseTrace(double correction) {
  if (trace_.empty()) return absl::OkStatus();
  ++batches_;
  std::vector<double> returns(trace_.size());
  double g = correction;
  for (size_t i = trace_.size(); i-- > 0;) {
    g = trace_[i].reward + options_.gamma * g;
    returns[i] = g;
  }
  std::vector<uint64_t> keys;
  std::vector<double> values;
  std::unordered_set<uint64_t> seen;
  const bool first_visit = options_.algorithm == Algorithm::kCTraceFirstVisit;
  for (size_t i = 0; i < trace_.size(); ++i) {
    if (first_visit && !seen.insert(trace_[i].key).second) continue;
    keys.push_back(trace_[i].key);
    values.push_back(returns[i]);
  }
  trace_.clear();
  return q_.Update(keys, values);
}

absl::StatusOr<int> Learner::Act(int state) {
  const int greedy = Greedy(state);
  int a = greedy;
  const double u = static_cast<double>(rng_() >> 11) * 0x1.0p-53;
  if (u < options_.epsilon) a = static_cast<int>(rng_() % static_cast<uint64_t>(q_.actions()));
  if (a != greedy) {
    ++exploratory_;
    // The policy stops being followed here: close the trace at `state`.
    if (options_.algorithm != Algorithm::kQLearning) {
      if (absl::Status s = CloseTrace(q_.Max(state)); !s.ok()) return s;
    }
  }
  last_key_ = static_cast<uint64_t>(state) * q_.actions() + a;
  return a;
}

absl::Status Learner::Observe(double reward, int next_state) {
  if (options_.algorithm == Algorithm::kQLearning) {
    const double target = reward + options_.gamma * q_.Max(next_state);
    ++batches_;
    return q_.Update({&last_key_, 1}, {&target, 1});
  }
  trace_.push_back({last_key_, reward});
  if (static_cast<int>(trace_.size()) >= options_.max_trace) return CloseTrace(q_.Max(next_state));
  return absl::OkStatus();
}

absl::Status Learner::Interrupt(int state) {
  if (options_.algorithm == Algorithm::kQLearning) return absl::OkStatus();
  return CloseTrace(q_.Max(state));
}

absl::Status Learner::Finish(int state) {
  if (absl::Status s = Interrupt(state); !s.ok()) return s;
  return q_.Sync();
}

}  // namespace ccbeta::learners
