#include "sim/paper/tracking.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <limits>
#include <map>
#include <random>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "absl/types/span.h"
#include "core/estimator_table.h"
#include "sim/paper/experiments.h"
#include "sim/paper/stats.h"
#include "sim/plot/gnuplot.h"

namespace ccbeta::paper {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

// Uniform [0, 1) and standard normal draws that any conforming standard
// library reproduces bit for bit.
class Noise {
 public:
  Noise(uint64_t seed, uint64_t run, uint64_t task) {
    std::seed_seq seq{static_cast<uint32_t>(seed), static_cast<uint32_t>(seed >> 32),
                      static_cast<uint32_t>(run), static_cast<uint32_t>(run >> 32),
                      static_cast<uint32_t>(task)};
    engine_.seed(seq);
  }
  double Uniform() { return static_cast<double>(engine_() >> 11) * 0x1.0p-53; }
  double Normal() {
    const double u1 = 1.0 - Uniform();  // (0, 1]: the log is finite
    const double u2 = Uniform();
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * M_PI * u2);
  }

 private:
  std::mt19937_64 engine_;
};

constexpr int kJumpAt = 5000;  // heavy-tails' jump and noise-change's widening

// Q_1..Q_N of `rule` on `z`. The buffers are reused from call to call: the
// leaderboard makes tens of thousands of runs, and allocating five fresh
// 80 KB arrays for each spent more time in the kernel's page faults than in
// the rules.
const std::vector<double>& Estimates(const StepSizeRule& rule, const std::vector<double>& z) {
  thread_local std::vector<double> estimates, betas, ccs;
  thread_local std::vector<uint64_t> counts, keys;
  const size_t n = z.size();
  estimates.resize(n);
  betas.resize(n);
  ccs.resize(n);
  counts.resize(n);
  keys.assign(n, 0);
  absl::StatusOr<EstimatorTable> table = EstimatorTable::Create(1, rule, 0.0);
  const absl::Status s =
      table->Apply(keys, z,
                   {absl::MakeSpan(estimates), absl::MakeSpan(betas), absl::MakeSpan(ccs),
                    absl::MakeSpan(counts)});
  if (!s.ok()) std::abort();  // every signal is finite and within bounds
  return estimates;
}

// What one rule did on one run.
struct RunStats {
  double tse = 0, error_sd = 0;
  std::vector<double> crossings;  // per jump; kInf for never
};

RunStats Score(const std::vector<double>& q, const TrackingSignal& s) {
  RunStats r;
  const size_t n = q.size();
  double sum = 0;
  for (size_t t = 0; t < n; ++t) {
    const double e = q[t] - s.mean[t];
    r.tse += e * e;
    sum += e;
  }
  const double mean = sum / static_cast<double>(n);
  double sq = 0;
  for (size_t t = 0; t < n; ++t) {
    const double e = q[t] - s.mean[t] - mean;
    sq += e * e;
  }
  r.error_sd = std::sqrt(sq / static_cast<double>(n));
  for (size_t j = 0; j < s.jumps.size(); ++j) {
    const size_t at = s.jumps[j];
    const size_t end = j + 1 < s.jumps.size() ? s.jumps[j + 1] : n;
    const double target = s.mean[at];
    const bool rising = target > s.mean[at - 1];
    double k = kInf;
    for (size_t t = at; t < end; ++t) {
      if (rising ? q[t] >= target : q[t] <= target) {
        k = static_cast<double>(t - at + 1);
        break;
      }
    }
    r.crossings.push_back(k);
  }
  return r;
}

StepSizeRule Param(absl::string_view name, const NamedParams& params = {}) {
  absl::StatusOr<StepSizeRule> rule = MakeParamRule(name, params);
  if (!rule.ok()) std::abort();  // the grids below lie inside every range
  return *rule;
}

StepSizeRule CcBetaWith(double k, CcBetaRule::Normalisation n, CcBetaRule::Weighting w) {
  CcBetaRule::Params p;
  p.k = k;
  p.normalisation = n;
  p.weighting = w;
  return *CcBetaRule::Create(p);
}

std::string Num(double v) { return absl::StrFormat("%.10g", v); }

}  // namespace

const std::vector<std::string>& TrackingTasks() {
  static const std::vector<std::string>* const tasks = new std::vector<std::string>{
      "exp1", "exp2", "random-walk", "sine", "square", "heavy-tails", "noise-change"};
  return *tasks;
}

absl::StatusOr<TrackingSignal> MakeTrackingSignal(const std::string& task, uint64_t seed,
                                                  uint64_t run) {
  const auto& tasks = TrackingTasks();
  const auto it = std::find(tasks.begin(), tasks.end(), task);
  if (it == tasks.end()) {
    return absl::InvalidArgumentError(absl::StrCat("unknown task \"", task, "\"; the tasks are ",
                                                   absl::StrJoin(tasks, ", ")));
  }
  TrackingSignal s;
  if (task == "exp1" || task == "exp2") {
    Signal paper = MakeSignal(seed, run, task == "exp2");
    s.signal = std::move(paper.signal);
    s.mean = std::move(paper.mean);
    if (task == "exp2") s.jumps = {static_cast<size_t>(kChangeAfter)};
    return s;
  }
  Noise noise(seed, run, static_cast<uint64_t>(it - tasks.begin()));
  s.signal.resize(kSteps);
  s.mean.resize(kSteps);
  double walk = 0;
  for (int t = 1; t <= kSteps; ++t) {
    double mean = 0, z_noise = (2.0 * noise.Uniform() - 1.0) * kNoiseHalfWidth;
    if (task == "random-walk") {
      walk += 0.01 * noise.Normal();
      mean = walk;
    } else if (task == "sine") {
      mean = std::sin(2.0 * M_PI * t / 1000.0);
    } else if (task == "square") {
      mean = ((t - 1) / 1000) % 2 == 1 ? 1.0 : 0.0;
    } else if (task == "heavy-tails") {
      mean = t > kJumpAt ? 1.0 : 0.0;
      // Student-t, 2 degrees of freedom: Z / sqrt(chi2_2 / 2), chi2_2 / 2 =
      // -log U.
      const double z = noise.Normal();
      z_noise = 0.1 * z / std::sqrt(-std::log(1.0 - noise.Uniform()));
    } else if (task == "noise-change" && t > kJumpAt) {
      z_noise *= 4.0;
    }
    s.mean[t - 1] = mean;
    s.signal[t - 1] = mean + z_noise;
  }
  for (size_t t = 1; t < s.mean.size(); ++t) {
    if (s.mean[t] != s.mean[t - 1] && task != "random-walk" && task != "sine") {
      s.jumps.push_back(t);
    }
  }
  return s;
}

std::vector<Contender> TrackingContenders() {
  using N = CcBetaRule::Normalisation;
  using W = CcBetaRule::Weighting;
  std::vector<Contender> out;
  auto ccbeta_variant = [&](const std::string& name, N n, W w) {
    Contender c{name, CcBetaWith(0.9, n, w), "k", {0.5, 0.7, 0.8, 0.9, 0.95, 0.98}, {}};
    for (double k : c.grid) c.grid_rules.push_back(CcBetaWith(k, n, w));
    out.push_back(std::move(c));
  };
  ccbeta_variant("ccbeta", N::kSign, W::kCc);
  ccbeta_variant("ccbeta-cc2", N::kSign, W::kCc2);
  ccbeta_variant("ccbeta-raw", N::kRaw, W::kCc);
  {
    Contender c{"fixed-0.1", *FixedRule::Create(0.1), "beta",
                {0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.3, 0.5}, {}};
    for (double b : c.grid) c.grid_rules.push_back(*FixedRule::Create(b));
    out.push_back(std::move(c));
  }
  out.push_back({"reducing", *ReducingRule::Create(), "", {}, {}});
  // Each parameter rule at its defaults, and the grid of its main parameter.
  const std::map<std::string, std::pair<std::string, std::vector<double>>> grids = {
      {"harmonic", {"a", {1, 3, 10, 30, 100, 300}}},
      {"polynomial", {"p", {0.5, 0.6, 0.7, 0.8, 0.9, 1.0}}},
      {"mcclain", {"target", {0.005, 0.01, 0.02, 0.05, 0.1, 0.2}}},
      {"stc", {"tau", {10, 30, 100, 300, 1000, 3000}}},
      {"kesten", {"a", {1, 3, 10, 30, 100}}},
      {"idbd", {"theta", {0.001, 0.003, 0.01, 0.03, 0.1, 0.3}}},
      {"autostep", {"mu", {0.001, 0.003, 0.01, 0.03, 0.1, 0.3}}},
      {"delta_bar_delta", {"kappa", {0.001, 0.003, 0.01, 0.035, 0.1}}},
      {"rmsprop", {"eta", {0.001, 0.003, 0.01, 0.03, 0.1, 0.3}}},
      {"adam", {"eta", {0.001, 0.003, 0.01, 0.03, 0.1, 0.3}}},
      {"osa", {"nu", {0.01, 0.02, 0.03, 0.05, 0.1, 0.2}}},
      {"ccpersist", {"c_slow", {2, 4, 9, 16, 25}}},
  };
  for (const ParamRuleKind& kind : ParamRuleKinds()) {
    const std::string name(kind.name);
    Contender c{name, Param(name), "", {}, {}};
    if (auto g = grids.find(name); g != grids.end()) {
      c.grid_param = g->second.first;
      c.grid = g->second.second;
      for (double v : c.grid) c.grid_rules.push_back(Param(name, {{c.grid_param, v}}));
    }
    out.push_back(std::move(c));
  }
  return out;
}

namespace {

// "RULE:NAME=VALUE;...": a parameter rule at other settings, untuned.
absl::StatusOr<Contender> ParamContender(const std::string& name, size_t colon) {
  NamedParams params;
  for (absl::string_view item :
       absl::StrSplit(absl::string_view(name).substr(colon + 1), ';', absl::SkipEmpty())) {
    std::pair<std::string, std::string> kv = absl::StrSplit(item, absl::MaxSplits('=', 1));
    double value = 0;
    if (!absl::SimpleAtod(kv.second, &value)) {
      return absl::InvalidArgumentError(
          absl::StrCat("bad parameter \"", item, "\" in \"", name, "\""));
    }
    params.emplace_back(kv.first, value);
  }
  absl::StatusOr<StepSizeRule> rule = MakeParamRule(name.substr(0, colon), params);
  if (!rule.ok()) return rule.status();
  return Contender{name, *std::move(rule), "", {}, {}};
}

// The contenders `names` asks for, in its order; every one if it is empty.
absl::StatusOr<std::vector<Contender>> ChooseContenders(const std::vector<std::string>& names) {
  std::vector<Contender> contenders = TrackingContenders();
  if (names.empty()) return contenders;
  std::vector<Contender> chosen;
  for (const std::string& name : names) {
    if (const size_t colon = name.find(':'); colon != std::string::npos) {
      absl::StatusOr<Contender> c = ParamContender(name, colon);
      if (!c.ok()) return c.status();
      chosen.push_back(*std::move(c));
      continue;
    }
    auto it = std::find_if(contenders.begin(), contenders.end(),
                           [&](const Contender& c) { return c.name == name; });
    if (it == contenders.end()) {
      std::vector<std::string> known;
      for (const Contender& c : contenders) known.push_back(c.name);
      return absl::InvalidArgumentError(absl::StrCat(
          "unknown rule \"", name, "\"; the rules are ", absl::StrJoin(known, ", ")));
    }
    chosen.push_back(*it);
  }
  return chosen;
}

// One contender on one task's signals: its scores at the defaults and, with
// --tuned, the best setting of its grid.
TrackingRow ScoreContender(const Contender& c, const std::string& task,
                           const std::vector<TrackingSignal>& signals,
                           const TrackingOptions& options) {
  TrackingRow row;
  row.task = task;
  row.rule = c.name;
  row.runs = options.runs;
  std::vector<double> tse, error_sd, crossings;
  for (const TrackingSignal& s : signals) {
    const RunStats r = Score(Estimates(c.rule, s.signal), s);
    tse.push_back(r.tse);
    error_sd.push_back(r.error_sd);
    crossings.insert(crossings.end(), r.crossings.begin(), r.crossings.end());
  }
  row.tse = Mean(tse);
  row.tse_sd = SampleSd(tse);
  row.error_sd = Mean(error_sd);
  if (!crossings.empty()) {
    std::sort(crossings.begin(), crossings.end());
    row.readapt_median = Quantile(crossings, 0.5);
    row.jumps = static_cast<int>(crossings.size());
    row.never_crossed = static_cast<int>(std::count(crossings.begin(), crossings.end(), kInf));
  }
  if (options.tuned && !c.grid.empty()) {
    row.tuned_param = c.grid_param;
    for (size_t g = 0; g < c.grid.size(); ++g) {
      double sum = 0;
      for (const TrackingSignal& s : signals) {
        sum += Score(Estimates(c.grid_rules[g], s.signal), s).tse;
      }
      const double mean = sum / static_cast<double>(signals.size());
      if (!row.tuned_tse || mean < *row.tuned_tse) {
        row.tuned_tse = mean;
        row.tuned_value = c.grid[g];
      }
    }
  }
  return row;
}

// Ranks the rows of one task by the default setting's TSE.
void Rank(absl::Span<TrackingRow> rows) {
  std::vector<TrackingRow*> order;
  for (TrackingRow& r : rows) order.push_back(&r);
  std::stable_sort(order.begin(), order.end(),
                   [](const TrackingRow* a, const TrackingRow* b) { return a->tse < b->tse; });
  for (size_t i = 0; i < order.size(); ++i) order[i]->rank = static_cast<int>(i) + 1;
}

}  // namespace

absl::StatusOr<std::vector<TrackingRow>> RunTracking(const TrackingOptions& options) {
  if (options.runs < 1) {
    return absl::InvalidArgumentError(absl::StrCat("runs must be >= 1, got ", options.runs));
  }
  std::vector<std::string> tasks = options.tasks.empty() ? TrackingTasks() : options.tasks;
  absl::StatusOr<std::vector<Contender>> contenders = ChooseContenders(options.rules);
  if (!contenders.ok()) return contenders.status();
  std::vector<TrackingRow> rows;
  for (const std::string& task : tasks) {
    // Every run's signal once; every rule and grid setting sees the same
    // noise (common random numbers).
    std::vector<TrackingSignal> signals;
    for (int run = 0; run < options.runs; ++run) {
      absl::StatusOr<TrackingSignal> s =
          MakeTrackingSignal(task, options.seed, static_cast<uint64_t>(run));
      if (!s.ok()) return s.status();
      signals.push_back(*std::move(s));
    }
    const size_t first = rows.size();
    for (const Contender& c : *contenders) {
      rows.push_back(ScoreContender(c, task, signals, options));
    }
    Rank(absl::MakeSpan(rows).subspan(first));
  }
  return rows;
}

std::string FormatTrackingCsv(const std::vector<TrackingRow>& rows) {
  std::string out =
      "task,rule,runs,tse,tse_sd,error_sd,readapt_median,jumps,never_crossed,rank,tuned_param,"
      "tuned_value,tuned_tse\n";
  for (const TrackingRow& r : rows) {
    absl::StrAppend(&out, r.task, ",", r.rule, ",", r.runs, ",", Num(r.tse), ",", Num(r.tse_sd),
                    ",", Num(r.error_sd), ",",
                    r.readapt_median ? Num(*r.readapt_median) : std::string(), ",", r.jumps, ",",
                    r.never_crossed, ",", r.rank, ",", r.tuned_param, ",",
                    r.tuned_value ? Num(*r.tuned_value) : std::string(), ",",
                    r.tuned_tse ? Num(*r.tuned_tse) : std::string(), "\n");
  }
  return out;
}

namespace {

// The rows as a grid: tasks and rules in their first order, and each cell.
struct Board {
  std::vector<std::string> tasks, rules;
  std::map<std::pair<std::string, std::string>, const TrackingRow*> cell;

  const TrackingRow* at(const std::string& task, const std::string& rule) const {
    return cell.at({task, rule});
  }
};

Board Tabulate(const std::vector<TrackingRow>& rows) {
  Board b;
  for (const TrackingRow& r : rows) {
    if (std::find(b.tasks.begin(), b.tasks.end(), r.task) == b.tasks.end()) {
      b.tasks.push_back(r.task);
    }
    if (std::find(b.rules.begin(), b.rules.end(), r.rule) == b.rules.end()) {
      b.rules.push_back(r.rule);
    }
    b.cell[{r.task, r.rule}] = &r;
  }
  return b;
}

}  // namespace

std::string FormatTrackingText(const std::vector<TrackingRow>& rows,
                               const TrackingOptions& options) {
  std::string out = absl::StrFormat(
      "Tracking leaderboard: %d runs per task, seed %d, %d steps per run. TSE = sum of\n"
      "squared errors against the true mean (mean +- sd over runs); error sd = sd of\n"
      "Q_t - mean_t; re-adapt = median steps to cross the new mean after a jump (never:\n"
      "jumps not crossed before the next); x ccbeta = TSE / ccbeta's; tuned = the best\n"
      "setting of the grid on these same runs.\n",
      options.runs, options.seed, kSteps);
  const Board board = Tabulate(rows);
  const std::vector<std::string>& tasks = board.tasks;
  const std::vector<std::string>& rules = board.rules;
  const auto& cell = board.cell;
  for (const std::string& task : tasks) {
    const auto cc = cell.find({task, "ccbeta"});
    absl::StrAppendFormat(&out, "\n%s\n%-4s %-16s %19s %8s %9s %9s %24s\n", task, "rank", "rule",
                          "TSE", "x ccbeta", "error sd", "re-adapt", "tuned TSE (setting)");
    std::vector<const TrackingRow*> sorted;
    for (const std::string& rule : rules) sorted.push_back(board.at(task, rule));
    std::sort(sorted.begin(), sorted.end(),
              [](const TrackingRow* a, const TrackingRow* b) { return a->rank < b->rank; });
    for (const TrackingRow* r : sorted) {
      std::string readapt = "-";
      if (r->jumps > 0) {
        readapt = r->readapt_median ? absl::StrFormat("%g", *r->readapt_median) : "never";
        if (r->never_crossed > 0) absl::StrAppend(&readapt, "*");
      }
      std::string tuned = "-";
      if (r->tuned_tse) {
        tuned = absl::StrFormat("%.3g (%s=%g)", *r->tuned_tse, r->tuned_param, *r->tuned_value);
      }
      const std::string ratio =
          cc != cell.end() ? absl::StrFormat("%.2f", r->tse / cc->second->tse) : "-";
      absl::StrAppendFormat(&out, "%-4d %-16s %10.3g +- %-6.2g %8s %9.4f %9s %24s\n", r->rank,
                            r->rule, r->tse, r->tse_sd, ratio, r->error_sd, readapt, tuned);
    }
  }
  absl::StrAppend(&out, "\n(* some jumps never crossed)\n\nRanks by TSE at the defaults\n");
  absl::StrAppendFormat(&out, "%-16s", "rule");
  for (const std::string& task : tasks) absl::StrAppendFormat(&out, " %12s", task);
  absl::StrAppendFormat(&out, " %9s\n", "mean rank");
  std::vector<std::pair<double, std::string>> by_mean;
  for (const std::string& rule : rules) {
    double sum = 0;
    for (const std::string& task : tasks) sum += board.at(task, rule)->rank;
    by_mean.push_back({sum / static_cast<double>(tasks.size()), rule});
  }
  std::stable_sort(by_mean.begin(), by_mean.end());
  for (const auto& [mean, rule] : by_mean) {
    absl::StrAppendFormat(&out, "%-16s", rule);
    for (const std::string& task : tasks) {
      absl::StrAppendFormat(&out, " %12d", board.at(task, rule)->rank);
    }
    absl::StrAppendFormat(&out, " %9.2f\n", mean);
  }
  return out;
}

namespace {

// The heatmap: x = task, y = rule (best mean rank at the top), colour =
// log10(TSE / the task's best TSE), each cell labelled with its TSE.
absl::Status WriteHeatmap(const Board& board, const TrackingOptions& options,
                          const std::filesystem::path& dir) {
  namespace fs = std::filesystem;
  const std::vector<std::string>& tasks = board.tasks;
  std::vector<std::string> rules = board.rules;
  std::map<std::string, double> best, rank_sum;
  for (const auto& [where, r] : board.cell) {
    best[r->task] = best.count(r->task) ? std::min(best[r->task], r->tse) : r->tse;
    rank_sum[r->rule] += r->rank;
  }
  std::stable_sort(rules.begin(), rules.end(), [&](const std::string& a, const std::string& b) {
    return rank_sum[a] > rank_sum[b];  // the best ends up at the top (highest y)
  });
  std::string heat;
  for (size_t y = 0; y < rules.size(); ++y) {
    for (size_t x = 0; x < tasks.size(); ++x) {
      const TrackingRow* r = board.at(tasks[x], rules[y]);
      absl::StrAppendFormat(&heat, "%d %d %.6g \"%.3g\"\n", x, y,
                            std::log10(r->tse / best[tasks[x]]), r->tse);
    }
    absl::StrAppend(&heat, "\n");
  }
  std::string xtics, ytics;
  for (size_t x = 0; x < tasks.size(); ++x) {
    absl::StrAppendFormat(&xtics, "%s\"%s\" %d", x ? ", " : "", tasks[x], x);
  }
  for (size_t y = 0; y < rules.size(); ++y) {
    absl::StrAppendFormat(&ytics, "%s\"%s\" %d", y ? ", " : "", rules[y], y);
  }
  if (absl::Status s = plot::WriteTextFile(fs::path(dir) / "tracking-tse.dat", heat); !s.ok()) {
    return s;
  }
  const std::string heat_gp = absl::StrFormat(
      "set terminal pngcairo size 1100,760 enhanced font 'Sans,10'\n"
      "set output 'tracking-tse.png'\n"
      "set title 'TSE of each rule at its defaults (%d runs); colour: log_{10}(TSE / best on "
      "the task)'\n"
      "set xtics (%s) noenhanced\nset ytics (%s) noenhanced\nset xtics rotate by -20\n"
      "set xrange [-0.5:%g]\nset yrange [-0.5:%g]\n"
      "set cbrange [0:3]\nset cblabel 'log_{10}(TSE / best)'\n"
      "set palette defined (0 '#1a9850', 1 '#fee08b', 2 '#f46d43', 3 '#a50026')\n"
      "unset key\n"
      "plot 'tracking-tse.dat' using 1:2:3 with image, '' using 1:2:4 with labels font ',9'\n",
      options.runs, xtics, ytics, static_cast<int>(tasks.size()) - 0.5,
      static_cast<int>(rules.size()) - 0.5);
  if (absl::Status s = plot::WriteTextFile(fs::path(dir) / "tracking-tse.gp", heat_gp); !s.ok()) {
    return s;
  }
  return plot::RunGnuplot(dir, "tracking-tse.gp");
}

// Traces: run 0 of each task, the true mean and four rules, over a window
// that shows the task's character.
absl::Status WriteTraces(const std::vector<std::string>& tasks, const TrackingOptions& options,
                         const std::filesystem::path& dir) {
  namespace fs = std::filesystem;
  const std::vector<std::string> traced = {"reducing", "ccbeta", "osa", "ccpersist"};
  std::vector<Contender> contenders = TrackingContenders();
  std::string multiplot =
      "set terminal pngcairo size 1200,1400 enhanced font 'Sans,10'\n"
      "set output 'tracking-traces.png'\n"
      "set multiplot layout 4,2 title 'Run 0 of each task: the true mean and four rules'\n"
      "set key top left opaque font ',8'\n";
  for (const std::string& task : tasks) {
    absl::StatusOr<TrackingSignal> s = MakeTrackingSignal(task, options.seed, 0);
    if (!s.ok()) return s.status();
    size_t from = 0, to = 2000;
    if (task == "exp2") from = 350, to = 500;
    if (task == "heavy-tails") from = 4900, to = 5200;
    if (task == "noise-change") from = 4000, to = 7000;
    if (task == "random-walk") to = 10000;
    std::vector<std::vector<double>> series;
    for (const std::string& name : traced) {
      for (const Contender& c : contenders) {
        if (c.name == name) series.push_back(Estimates(c.rule, s->signal));  // a copy
      }
    }
    std::string data = "# step mean signal " + absl::StrJoin(traced, " ") + "\n";
    for (size_t t = from; t < to; ++t) {
      absl::StrAppendFormat(&data, "%d %.6g %.6g", t + 1, s->mean[t], s->signal[t]);
      for (const auto& q : series) absl::StrAppendFormat(&data, " %.6g", q[t]);
      absl::StrAppend(&data, "\n");
    }
    const std::string file = absl::StrCat("tracking-", task, ".dat");
    if (absl::Status st = plot::WriteTextFile(fs::path(dir) / file, data); !st.ok()) return st;
    absl::StrAppendFormat(&multiplot,
                          "set title '%s'\nset yrange [*:*]\n"
                          "plot '%s' using 1:3 with points pt 7 ps 0.15 lc rgb '#bbbbbb' "
                          "title 'z', '' using 1:2 with lines lw 2 lc rgb 'black' title 'mean'",
                          task, file);
    const char* colours[] = {"#4575b4", "#d73027", "#1a9850", "#984ea3"};
    for (size_t i = 0; i < traced.size(); ++i) {
      absl::StrAppendFormat(&multiplot, ", '' using 1:%d with lines lw 1.3 lc rgb '%s' title '%s'",
                            4 + i, colours[i], traced[i]);
    }
    absl::StrAppend(&multiplot, "\n");
  }
  absl::StrAppend(&multiplot, "unset multiplot\n");
  if (absl::Status s = plot::WriteTextFile(fs::path(dir) / "tracking-traces.gp", multiplot);
      !s.ok()) {
    return s;
  }
  return plot::RunGnuplot(dir, "tracking-traces.gp");
}

}  // namespace

absl::Status WriteTrackingPlots(const std::vector<TrackingRow>& rows,
                                const TrackingOptions& options, const std::string& dir) {
  namespace fs = std::filesystem;
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) return absl::InternalError(absl::StrCat("cannot create ", dir, ": ", ec.message()));
  if (absl::Status s = plot::WriteTextFile(fs::path(dir) / "tracking.csv", FormatTrackingCsv(rows));
      !s.ok()) {
    return s;
  }

  const Board board = Tabulate(rows);
  if (absl::Status s = WriteHeatmap(board, options, dir); !s.ok()) return s;
  return WriteTraces(board.tasks, options, dir);
}

}  // namespace ccbeta::paper
