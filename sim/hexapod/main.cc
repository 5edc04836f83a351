// ccbeta-hexapod: the simulated hexapod learning to walk.
//
//   ccbeta-hexapod run --learner ctrace-mv|ctrace-fv|q1 --rule ccbeta|fixed-0.1|...
//                      [--steps 10000] [--runs 5] [--server ADDR] --out DIR
//   ccbeta-hexapod figures [--steps 10000] [--runs 5] [--server ADDR] --out DIR
//
// Both take --surface (carpet, tile, rough, or a schedule such as
// "carpet,rough@5000"), --seed, and the learner's --gamma, --epsilon and
// --max_trace.
//
// `run` writes DIR/speed.csv (average forward speed per window of 100 steps,
// each run and their mean) and DIR/speed.png. `figures` writes the paper's
// Figures 7 (multiple-visit C-Trace) and 8 (first-visit), fixed beta 0.1
// against ccBeta, each the mean of the runs, and prints how they compare.

#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <functional>
#include <iostream>
#include <numeric>
#include <string>
#include <thread>
#include <vector>

#include "CLI/CLI.hpp"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "sim/hexapod/hexapod.h"
#include "sim/hexapod/learn.h"
#include "sim/learners/rule_names.h"
#include "sim/plot/gnuplot.h"

namespace {

using namespace ccbeta;  // NOLINT: a program's main file

constexpr int kWindow = 100;

struct Settings {
  int steps = 10000;
  int runs = 5;
  uint64_t seed = 1997;
  std::string server;  // empty: in process
  std::vector<std::string> seeds;  // in a cluster, the other nodes
  std::string surface = "carpet";
  double gamma = learners::LearnOptions().gamma;
  double epsilon = learners::LearnOptions().epsilon;
  int max_trace = learners::LearnOptions().max_trace;
  int jobs = 1;  // runs learned at once
};

// Mean speed of each window of kWindow steps.
std::vector<double> Windows(const std::vector<double>& speed) {
  std::vector<double> out;
  for (size_t i = 0; i + kWindow <= speed.size(); i += kWindow) {
    out.push_back(std::accumulate(speed.begin() + i, speed.begin() + i + kWindow, 0.0) / kWindow);
  }
  return out;
}

// Every run of one learner and rule: per-window speeds, one vector per run,
// and how many batches went to the Q-tables.
struct Series {
  std::vector<std::vector<double>> runs;
  int64_t batches = 0;
};

absl::StatusOr<Series> RunSeries(const std::string& learner,
                                                           const std::string& rule_name,
                                                           const Settings& s, Client* client) {
  absl::StatusOr<learners::Algorithm> algorithm = learners::ParseAlgorithm(learner);
  if (!algorithm.ok()) return algorithm.status();
  absl::StatusOr<learners::RuleChoice> rule = learners::ParseRule(rule_name);
  if (!rule.ok()) return rule.status();
  absl::StatusOr<std::vector<hexapod::SurfaceChange>> surfaces =
      hexapod::ParseSurfaceSchedule(s.surface);
  if (!surfaces.ok()) return surfaces.status();
  const bool bar = isatty(STDERR_FILENO) == 1;
  std::vector<std::vector<double>> runs(static_cast<size_t>(s.runs));
  std::vector<absl::Status> failures(static_cast<size_t>(s.runs));
  std::atomic<int> next_run{0};
  std::atomic<int64_t> steps_done{0};
  std::atomic<int64_t> batches{0};
  const int64_t total_steps = static_cast<int64_t>(s.runs) * s.steps;
  // Each worker takes the next run; a run depends only on its own seeds, so
  // the results do not depend on --jobs.
  auto work = [&] {
    for (int run; (run = next_run.fetch_add(1)) < s.runs;) {
      absl::Status& failure = failures[static_cast<size_t>(run)];
      std::unique_ptr<learners::QStore> q;
      if (client != nullptr) {
        const std::string table = absl::StrCat("hexapod.", learner, ".", rule_name, ".run", run);
        absl::StatusOr<std::unique_ptr<learners::RemoteQStore>> remote =
            learners::RemoteQStore::Create(client, table, hexapod::kStates, hexapod::kActions,
                                           rule->wire, absl::StrCat("ccbeta-hexapod/", table));
        if (!remote.ok()) {
          failure = remote.status();
          continue;
        }
        q = std::move(*remote);
      } else {
        q = *learners::LocalQStore::Create(hexapod::kStates, hexapod::kActions, rule->rule);
      }
      hexapod::Hexapod robot(s.seed + static_cast<uint64_t>(run), *surfaces);
      learners::LearnOptions o;
      o.algorithm = *algorithm;
      o.gamma = s.gamma;
      o.epsilon = s.epsilon;
      o.max_trace = s.max_trace;
      o.seed = s.seed * 7919 + static_cast<uint64_t>(run);
      auto progress = [&](int) {
        const int64_t done_steps = steps_done.fetch_add(100) + 100;
        if (!bar) return;
        const double done = static_cast<double>(done_steps) / static_cast<double>(total_steps);
        const int filled = static_cast<int>(done * 40);
        std::fprintf(stderr, "\r%-9s %-10s [%s%s] %3d%%", learner.c_str(), rule_name.c_str(),
                     std::string(filled, '#').c_str(), std::string(40 - filled, '.').c_str(),
                     static_cast<int>(done * 100));
      };
      absl::StatusOr<learners::LearnResult> result =
          learners::Learn(robot, *q, o, s.steps, progress);
      if (!result.ok()) {
        failure = result.status();
        continue;
      }
      runs[static_cast<size_t>(run)] = Windows(result->speed);
      batches += result->batches;
    }
  };
  std::vector<std::thread> workers;
  for (int j = 1; j < std::min(s.jobs, s.runs); ++j) workers.emplace_back(work);
  work();
  for (std::thread& w : workers) w.join();
  if (bar) std::fprintf(stderr, "\n");
  for (const absl::Status& f : failures) {
    if (!f.ok()) return f;
  }
  return Series{std::move(runs), batches.load()};
}

std::vector<double> MeanOfRuns(const std::vector<std::vector<double>>& runs) {
  std::vector<double> mean(runs[0].size(), 0.0);
  for (const auto& r : runs) {
    for (size_t i = 0; i < r.size(); ++i) mean[i] += r[i] / static_cast<double>(runs.size());
  }
  return mean;
}

double Average(const std::vector<double>& v, size_t from, size_t to) {
  to = std::min(to, v.size());
  if (from >= to) return 0.0;
  return std::accumulate(v.begin() + from, v.begin() + to, 0.0) / static_cast<double>(to - from);
}

// Window-to-window standard deviation: how steady the learning is.
double Roughness(const std::vector<double>& v, size_t from) {
  double sum = 0;
  int n = 0;
  for (size_t i = from + 1; i < v.size(); ++i, ++n) sum += (v[i] - v[i - 1]) * (v[i] - v[i - 1]);
  return n > 0 ? std::sqrt(sum / n) : 0.0;
}

absl::Status Plot(const std::filesystem::path& dir, const std::string& stem,
                  const std::string& title, const std::vector<std::string>& columns) {
  std::string gp = absl::StrFormat(
      "set terminal pngcairo size 960,600 enhanced font 'Sans,11'\nset output '%s.png'\n"
      "set datafile separator ','\nset title '%s'\nset xlabel 'time step'\n"
      "set ylabel 'average forward speed (cm/s, per %d steps)'\nset key top left box opaque\n"
      "set grid\nplot ",
      stem, title, kWindow);
  std::vector<std::string> plots;
  for (size_t i = 0; i < columns.size(); ++i) {
    plots.push_back(absl::StrFormat("'%s.csv' using 1:%d with lines lw 2 title '%s'", stem,
                                    static_cast<int>(i) + 2, columns[i]));
  }
  gp += absl::StrJoin(plots, ", \\\n     ") + "\n";
  if (absl::Status s = plot::WriteTextFile(dir / (stem + ".gp"), gp); !s.ok()) return s;
  return plot::RunGnuplot(dir, stem + ".gp");
}

std::string Csv(const std::vector<std::string>& header, const std::vector<std::vector<double>>& cols) {
  std::string out = "step," + absl::StrJoin(header, ",") + "\n";
  for (size_t w = 0; w < cols[0].size(); ++w) {
    absl::StrAppend(&out, (w + 1) * kWindow);
    for (const auto& c : cols) absl::StrAppendFormat(&out, ",%.6g", c[w]);
    out += "\n";
  }
  return out;
}

int Fail(const absl::Status& s) {
  std::cerr << "ccbeta-hexapod: " << s.message() << "\n";
  return absl::IsInvalidArgument(s) ? 2 : 1;
}

// The options both commands take.
void AddCommonOptions(CLI::App* sub, Settings* s, std::string* out) {
  sub->add_option("--steps", s->steps, "control steps per run (0.36 s each)")
      ->capture_default_str()
      ->check(CLI::Range(kWindow, 100000000));
  sub->add_option("--runs", s->runs, "runs to average")
      ->capture_default_str()
      ->check(CLI::Range(1, 100000000));
  sub->add_option("--seed", s->seed, "base seed")->capture_default_str();
  sub->add_option("--jobs", s->jobs,
                  "runs learned at once, each on its own thread (and "
                  "stream); results do not depend on it")
      ->capture_default_str()
      ->check(CLI::Range(1, 64));
  sub->add_option("--server", s->server, "learn through this ccbetad (default: in process)");
  sub->add_option("--seeds", s->seeds,
                  "in a cluster, other nodes (comma-separated): where a stream asks for its table "
                  "when its node stops answering")
      ->delimiter(',');
  sub->add_option("--surface", s->surface,
                  "carpet, tile or rough, or a schedule such as carpet,rough@5000")
      ->capture_default_str();
  sub->add_option("--gamma", s->gamma, "discount")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 1.0));
  sub->add_option("--epsilon", s->epsilon, "probability of a random action")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 1.0));
  sub->add_option("--max_trace", s->max_trace, "steps after which a trace is closed")
      ->capture_default_str()
      ->check(CLI::Range(1, 1000000));
  sub->add_option("--out", *out, "folder for the CSV and PNG")->capture_default_str();
}

// `run`: one learner and rule, its mean speed, speed.{csv,gp,png}.
int RunOne(const std::string& learner, const std::string& rule, const Settings& s, Client* client,
           const std::string& out, const std::function<double()>& seconds) {
  const std::filesystem::path dir(out);
  absl::StatusOr<Series> series = RunSeries(learner, rule, s, client);
  if (!series.ok()) return Fail(series.status());
  const double learned = seconds();
  std::vector<std::vector<double>> cols = series->runs;
  std::vector<std::string> header;
  for (int r = 0; r < s.runs; ++r) header.push_back(absl::StrCat("run", r + 1));
  const std::vector<double> mean = MeanOfRuns(series->runs);
  cols.push_back(mean);
  header.push_back("mean");
  if (absl::Status st = plot::WriteTextFile(dir / "speed.csv", Csv(header, cols)); !st.ok()) {
    return Fail(st);
  }
  if (absl::Status st =
          Plot(dir, "speed", absl::StrCat(learner, ", ", rule, ": mean of ", s.runs, " runs"),
               {"mean of runs"});
      !st.ok()) {
    return Fail(st);
  }
  std::printf(
      "%s with %s, %d runs x %d steps: mean speed %.3f cm/s (first 10%%: %.3f, last "
      "10%%: %.3f), %lld batches learned in %.2f s\nwrote %s/speed.{csv,gp,png}\n",
      learner.c_str(), rule.c_str(), s.runs, s.steps, Average(mean, 0, mean.size()),
      Average(mean, 0, mean.size() / 10), Average(mean, mean.size() * 9 / 10, mean.size()),
      static_cast<long long>(series->batches), learned, out.c_str());
  return 0;
}

// `figures`: Figures 7 and 8, each learner with fixed beta 0.1 and ccBeta.
int RunFigures(const Settings& s, Client* client, const std::string& out,
               const std::function<double()>& seconds) {
  const std::filesystem::path dir(out);
  std::printf("Figures 7 and 8: mean of %d runs x %d steps, %s, %s\n", s.runs, s.steps,
              s.surface.c_str(), client != nullptr ? "through ccbetad" : "in process");
  int64_t batches = 0;
  std::printf("%-10s %-10s %8s %8s %8s %8s %8s %8s\n", "learner", "rule", "mean", "2nd half",
              "last 20%", "rough", "run rgh", "drop");
  for (const auto& [number, which] :
       {std::pair{7, std::string("ctrace-mv")}, std::pair{8, std::string("ctrace-fv")}}) {
    std::vector<std::vector<double>> means;
    for (const std::string r : {"fixed-0.1", "ccbeta"}) {
      absl::StatusOr<Series> series = RunSeries(which, r, s, client);
      if (!series.ok()) return Fail(series.status());
      batches += series->batches;
      const std::vector<double> mean = MeanOfRuns(series->runs);
      const size_t n = mean.size();
      // Within each run: how rough, and the worst fall from the 60-80%
      // stretch to the last 20% (the paper's first-visit, fixed-beta
      // collapse at about step 8,000 of 10,000).
      double run_roughness = 0, worst_drop = 0;
      for (const std::vector<double>& run : series->runs) {
        run_roughness += Roughness(run, n / 2) / static_cast<double>(series->runs.size());
        const double before = Average(run, n * 3 / 5, n * 4 / 5);
        if (before > 0) {
          worst_drop = std::max(worst_drop, 1.0 - Average(run, n * 4 / 5, n) / before);
        }
      }
      std::printf("%-10s %-10s %8.3f %8.3f %8.3f %8.3f %8.3f %7.0f%%\n", which.c_str(), r.c_str(),
                  Average(mean, 0, n), Average(mean, n / 2, n), Average(mean, n * 4 / 5, n),
                  Roughness(mean, n / 2), run_roughness, 100 * worst_drop);
      means.push_back(mean);
    }
    const std::string stem = absl::StrCat("figure", number);
    if (absl::Status st =
            plot::WriteTextFile(dir / (stem + ".csv"), Csv({"fixed_0.1", "ccbeta"}, means));
        !st.ok()) {
      return Fail(st);
    }
    if (absl::Status st =
            Plot(dir, stem,
                 absl::StrCat("Figure ", number, ": ", number == 7 ? "multiple" : "first",
                              "-visit C-Trace, mean of ", s.runs, " runs"),
                 {"fixed beta = 0.1", "ccBeta"});
        !st.ok()) {
      return Fail(st);
    }
  }
  std::printf(
      "speeds in cm/s. rough: rms change between consecutive %d-step windows of the "
      "mean curve in the second half (lower is steadier); run rgh: the same within each "
      "run, averaged; drop: the worst run's fall from its 60-80%% stretch to its last "
      "20%%\n%lld batches learned and plotted in %.2f s\n"
      "wrote %s/figure7.{csv,gp,png} and figure8.{csv,gp,png}\n",
      kWindow, static_cast<long long>(batches), seconds(), out.c_str());
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{
      "The simulated hexapod learning to walk with C-Trace, through ccbetad or in process"};
  app.require_subcommand(1);
  Settings s;
  std::string learner = "ctrace-mv", rule = "ccbeta", out = "var/hexapod";
  CLI::App* run = app.add_subcommand("run", "Learn with one learner and rule");
  AddCommonOptions(run, &s, &out);
  run->add_option("--learner", learner, "ctrace-mv, ctrace-fv or q1")->capture_default_str();
  run->add_option("--rule", rule,
                  "ccbeta, ccbeta-cc2, ccbeta-raw, reducing, fixed-BETA, or any rule of "
                  "docs/RULES.md by name (ccpersist, osa, ...)")
      ->capture_default_str();
  CLI::App* figures = app.add_subcommand("figures", "The paper's Figures 7 and 8");
  AddCommonOptions(figures, &s, &out);
  CLI11_PARSE(app, argc, argv);

  std::unique_ptr<Client> client;
  if (!s.server.empty()) {
    Client::Options options;
    options.seeds = s.seeds;
    client = Client::Connect(s.server, options);
  }
  std::error_code ec;
  std::filesystem::create_directories(out, ec);
  const auto start = std::chrono::steady_clock::now();
  auto seconds = [&start] {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  };
  if (run->parsed()) return RunOne(learner, rule, s, client.get(), out, seconds);
  return RunFigures(s, client.get(), out, seconds);
}
