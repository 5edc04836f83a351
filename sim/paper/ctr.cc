#include "sim/paper/ctr.h"

#include <algorithm>
#include <functional>
#include <map>
#include <random>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "core/estimator_table.h"

namespace ccbeta::paper {
namespace {

// One visit of an episode: the state-action's key and the reward after it.
struct Step {
  uint64_t key;
  double reward;
};

// Unequal initial estimates of B and C: the 1-step returns of (A,0) are then
// both biased (their mean is not 0) and noisy (B or C, by chance).
constexpr double kInitialB = 1.0;
constexpr double kInitialC = 0.0;

// Welford's running mean and variance: exact (zero) for a constant series,
// where sum-of-squares would leave rounding noise.
struct Accumulator {
  double mean = 0, m2 = 0;
  int n = 0;
  void Add(double x) {
    ++n;
    const double delta = x - mean;
    mean += delta / n;
    m2 += delta * (x - mean);
  }
};

struct Learner {
  int n;  // return length
  EstimatorTable q;
};

// What a learner would be fed for every visit of `episode`: the n-step CTR
// r_t + ... + gamma^{n-1} r_{t+n-1} + gamma^n max_a Q(s_{t+n}, a), where
// every state of these domains has one estimator per action, `best(t)`
// gives max_a Q at step t's state, and past the end of the episode the
// correction is 0 (terminal).
std::vector<double> Returns(const std::vector<Step>& episode, int n, double gamma,
                            const std::function<double(size_t)>& best) {
  std::vector<double> out;
  for (size_t t = 0; t < episode.size(); ++t) {
    double g = 0, discount = 1;
    size_t i = t;
    for (; i < episode.size() && i < t + static_cast<size_t>(n); ++i) {
      g += discount * episode[i].reward;
      discount *= gamma;
    }
    if (i < episode.size()) g += discount * best(i);
    out.push_back(g);
  }
  return out;
}

}  // namespace

namespace {

// The two learners of a run, 1-step and 2-step, each with its own table.
std::vector<Learner> NewLearners(bool mdp, const StepSizeRule& rule) {
  std::vector<Learner> learners;
  for (int n : {1, 2}) {
    Learner l{n, *EstimatorTable::Create(mdp ? 3 : 4, rule, 0.0)};
    if (mdp) {
      // The initial estimates of B and C that make 1-step returns for
      // (A,0) biased and noisy.
      EntryState b, c;
      b.estimate = kInitialB;
      c.estimate = kInitialC;
      l.q.Restore(1, b).IgnoreError();
      l.q.Restore(2, c).IgnoreError();
    }
    learners.push_back(std::move(l));
  }
  return learners;
}

// One episode of two steps: from A, then from its successor (then terminal).
std::vector<Step> DrawEpisode(bool mdp, std::mt19937_64& rng) {
  std::vector<Step> episode(2);
  if (mdp) {
    episode[0] = {0, 0.0};
    episode[1] = {(rng() >> 63) ? uint64_t{1} : uint64_t{2}, 0.0};
  } else {
    const uint64_t a = rng() >> 63;
    episode[0] = {a, 0.0};
    episode[1] = {2, static_cast<double>(a)};
  }
  return episode;
}

// What the paper says of the estimator `key`'s returns, for n and stage.
std::string PaperSays(bool mdp, uint64_t key, int n, const std::string& stage) {
  if (mdp) {
    return n != 1             ? "unbiased, zero variance at every stage"
           : stage == "early" ? "biased and noisy, by the initial Q(B), Q(C)"
                              : "both fade as Q(B), Q(C) converge to 0";
  }
  if (key == 2) return "non-zero variance while both actions are tried, for every n";
  return n == 1 ? "non-zero variance (and bias)" : "zero variance, converges to its true value";
}

// stats[n][stage][key]: the returns fed to each estimator, early and late.
using CtrStats = std::map<int, std::map<std::string, std::map<uint64_t, Accumulator>>>;

// One run: `o.episodes` episodes, each fed to both learners.
void RunOnce(bool mdp, const CtrOptions& o, int run, CtrStats& stats) {
  std::mt19937_64 rng(o.seed * 1000003u + static_cast<uint64_t>(run));
  std::vector<Learner> learners = NewLearners(mdp, o.rule);
  for (int e = 1; e <= o.episodes; ++e) {
    const std::vector<Step> episode = DrawEpisode(mdp, rng);
    const char* stage = e <= o.window ? "early" : e > o.episodes - o.window ? "late" : nullptr;
    for (Learner& l : learners) {
      // State of step t: where max_a Q is taken for a correction at t.
      auto best = [&](size_t t) {
        if (mdp) return l.q.entry(episode[t].key).estimate;
        return l.q.entry(2).estimate;  // B has one action; A is never a successor
      };
      const std::vector<double> g = Returns(episode, l.n, o.gamma, best);
      for (size_t t = 0; t < episode.size(); ++t) {
        if (stage != nullptr) stats[l.n][stage][episode[t].key].Add(g[t]);
      }
      std::vector<uint64_t> keys;
      for (const Step& s : episode) keys.push_back(s.key);
      l.q.Apply(keys, g).IgnoreError();  // finite by construction
    }
  }
}

}  // namespace

std::vector<CtrRow> RunCtrExperiment(int figure, const CtrOptions& o) {
  const bool mdp = figure == 1;
  // Keys: MDP states A, B, C with one action each (keys 0, 1, 2); NMDP
  // (state, action) over shape [2, 2]: (A,0) 0, (A,1) 1, (B,0) 2.
  const std::vector<std::string> names =
      mdp ? std::vector<std::string>{"(A,0)", "(B,0)", "(C,0)"}
          : std::vector<std::string>{"(A,0)", "(A,1)", "(B,0)"};
  const std::vector<uint64_t> reported = mdp ? std::vector<uint64_t>{0}
                                             : std::vector<uint64_t>{0, 1, 2};
  const std::vector<double> truth =
      mdp ? std::vector<double>{0.0} : std::vector<double>{0.0, o.gamma, 0.5};
  CtrStats stats;
  for (int run = 0; run < o.runs; ++run) RunOnce(mdp, o, run, stats);

  std::vector<CtrRow> rows;
  for (size_t i = 0; i < reported.size(); ++i) {
    const uint64_t key = reported[i];
    for (int n : {1, 2}) {
      for (const char* stage : {"early", "late"}) {
        const Accumulator& a = stats[n][stage][key];
        CtrRow row;
        row.estimator = names[key];
        row.n = n;
        row.stage = stage;
        row.true_value = truth[i];
        row.bias = a.mean - truth[i];
        row.variance = a.n > 0 ? a.m2 / a.n : 0.0;
        row.samples = a.n;
        row.paper = PaperSays(mdp, key, n, stage);
        rows.push_back(row);
      }
    }
  }
  return rows;
}

std::string FormatCtrText(int figure, const std::vector<CtrRow>& rows, const CtrOptions& o) {
  std::string out = absl::StrFormat(
      "Figure %d: %s\nreturns fed to each estimator in the first and last %d of %d episodes, "
      "%d runs, gamma %g, rule %s\n\n",
      figure,
      figure == 1 ? "the 4-state MDP (A -> B or C, all rewards 0; Q0(B) = 1, Q0(C) = 0)"
                  : "the 3-state NMDP (A -0/1-> B, B's reward = the action taken from A)",
      o.window, o.episodes, o.runs, o.gamma, DescribeRule(o.rule));
  absl::StrAppendFormat(&out, "%-9s %2s %-6s %7s %10s %10s   %s\n", "estimator", "n", "stage",
                        "true", "bias", "variance", "the paper");
  for (const CtrRow& r : rows) {
    absl::StrAppendFormat(&out, "%-9s %2d %-6s %7.3f %10.4f %10.4f   %s\n", r.estimator, r.n,
                          r.stage, r.true_value, r.bias, r.variance, r.paper);
  }
  return out;
}

std::string FormatCtrCsv(const std::vector<CtrRow>& rows) {
  std::string out = "estimator,n,stage,true_value,bias,variance,samples\n";
  for (const CtrRow& r : rows) {
    absl::StrAppend(&out, "\"", r.estimator, "\",", r.n, ",", r.stage, ",",
                    absl::StrFormat("%.10g,%.10g,%.10g", r.true_value, r.bias, r.variance), ",",
                    r.samples, "\n");
  }
  return out;
}

}  // namespace ccbeta::paper
