// ccbeta-paper: the simulation experiments of Pendrith & Ryan (1997).
//
//   ccbeta-paper table1 [--runs N] [--seed S] [--format=text|csv]
//   ccbeta-paper table2 [--runs N] [--seed S] [--format=text|csv]
//   ccbeta-paper figure3 [--out DIR] [--seed S] [--run R]
//   ccbeta-paper figure4 [--out DIR] [--seed S] [--run R]
//   ccbeta-paper figure1|figure2 [--runs N] [--episodes E] [--gamma G] [--format=text|csv]
//   ccbeta-paper tracking [--runs N] [--seed S] [--tasks T,..] [--rules R,..]
//                         [--format=text|csv] [--out DIR] [--no-tuned]

#include <iostream>
#include <string>

#include "CLI/CLI.hpp"
#include "sim/paper/ctr.h"
#include "sim/paper/experiments.h"
#include "sim/paper/figures.h"
#include "sim/paper/tracking.h"

namespace {

using ccbeta::paper::ExperimentOptions;
using ccbeta::paper::FigureOptions;

int RunTable(int number, const ExperimentOptions& options, const std::string& format) {
  const std::vector<ccbeta::paper::PaperRule> rules = ccbeta::paper::PaperRules();
  absl::StatusOr<std::vector<ccbeta::paper::RuleSummary>> rows =
      ccbeta::paper::RunExperiment(rules, /*step_change=*/number == 2, options);
  if (!rows.ok()) {
    std::cerr << "ccbeta-paper: " << rows.status().message() << "\n";
    return 2;
  }
  if (format == "csv") {
    std::cout << (number == 1 ? ccbeta::paper::FormatTable1Csv(*rows)
                              : ccbeta::paper::FormatTable2Csv(*rows));
  } else {
    std::cout << (number == 1 ? ccbeta::paper::FormatTable1Text(*rows, options)
                              : ccbeta::paper::FormatTable2Text(*rows, options));
  }
  return 0;
}

int RunFigure(int number, const FigureOptions& options) {
  const absl::Status status = ccbeta::paper::WriteFigure(number, options);
  if (!status.ok()) {
    std::cerr << "ccbeta-paper: " << status.message() << "\n";
    return 1;
  }
  std::cout << "wrote " << options.out_dir << "/figure" << number << ".{csv,gp,png}\n";
  return 0;
}

// What the command line chose, and each command's options.
struct Choices {
  std::string format = "text";
  ExperimentOptions experiment;
  int table = 0;  // 1 or 2
  FigureOptions figure;
  int figure_number = 0;  // 3 or 4
  ccbeta::paper::CtrOptions ctr;
  int ctr_figure = 0;  // 1 or 2
  ccbeta::paper::TrackingOptions tracking;
  std::string tracking_out;
  bool tracking_chosen = false, no_tuned = false;
};

void AddTableCommands(CLI::App* app, Choices* c) {
  for (int n : {1, 2}) {
    CLI::App* table = app->add_subcommand(
        "table" + std::to_string(n),
        n == 1 ? "Experiment 1 (noisy zero): TSE and std dev of the estimate per rule"
               : "Experiment 2 (noisy step): TSE and steps to crossing per rule");
    table->add_option("--runs", c->experiment.runs, "independent noise sequences")
        ->capture_default_str()
        ->check(CLI::Range(1, 100000000));
    table->add_option("--seed", c->experiment.seed, "base seed")->capture_default_str();
    table->add_option("--format", c->format, "output format")
        ->capture_default_str()
        ->check(CLI::IsMember({"text", "csv"}));
    table->callback([c, n] { c->table = n; });
  }
}

void AddFigureCommands(CLI::App* app, Choices* c) {
  for (int n : {3, 4}) {
    CLI::App* fig = app->add_subcommand(
        "figure" + std::to_string(n),
        n == 3 ? "Fixed and reducing beta around the step (steps 390-440): CSV and PNG"
               : "ccBeta around the step (steps 390-440), with its step size: CSV and PNG");
    fig->add_option("--out", c->figure.out_dir, "folder for figureN.csv, .gp and .png")
        ->capture_default_str();
    fig->add_option("--seed", c->figure.seed, "base seed")->capture_default_str();
    fig->add_option("--run", c->figure.run, "which noise sequence of the seed")
        ->capture_default_str();
    fig->callback([c, n] { c->figure_number = n; });
  }
}

void AddCtrCommands(CLI::App* app, Choices* c) {
  for (int n : {1, 2}) {
    CLI::App* fig = app->add_subcommand(
        "figure" + std::to_string(n),
        n == 1 ? "The 4-state MDP: bias and variance of 1-step vs longer returns"
               : "The 3-state NMDP: bias and variance of 1-step vs longer returns");
    fig->add_option("--runs", c->ctr.runs, "independent runs")
        ->capture_default_str()
        ->check(CLI::Range(1, 100000000));
    fig->add_option("--episodes", c->ctr.episodes, "episodes per run")
        ->capture_default_str()
        ->check(CLI::Range(2, 10000000));
    fig->add_option("--window", c->ctr.window, "episodes in the early and the late window")
        ->capture_default_str()
        ->check(CLI::Range(1, 100000000));
    fig->add_option("--gamma", c->ctr.gamma, "discount")
        ->capture_default_str()
        ->check(CLI::Range(0.0, 1.0));
    fig->add_option("--seed", c->ctr.seed, "base seed")->capture_default_str();
    fig->add_option("--format", c->format, "output format")
        ->capture_default_str()
        ->check(CLI::IsMember({"text", "csv"}));
    fig->callback([c, n] { c->ctr_figure = n; });
  }
}

void AddTrackingCommand(CLI::App* app, Choices* c) {
  CLI::App* t = app->add_subcommand(
      "tracking",
      "The leaderboard: every rule at its defaults on seven tracking tasks, with each rule's "
      "best grid setting per task (tuned)");
  t->add_option("--runs", c->tracking.runs, "independent noise sequences per task")
      ->capture_default_str()
      ->check(CLI::Range(1, 100000000));
  t->add_option("--seed", c->tracking.seed, "base seed")->capture_default_str();
  t->add_option("--tasks", c->tracking.tasks, "tasks to run (default: all)")->delimiter(',');
  t->add_option("--rules", c->tracking.rules,
                "rules to run (default: all); RULE:NAME=VALUE;... for other settings of a "
                "parameter rule, e.g. ccpersist:c_slow=4")
      ->delimiter(',');
  t->add_option("--format", c->format, "output format")
      ->capture_default_str()
      ->check(CLI::IsMember({"text", "csv"}));
  t->add_option("--out", c->tracking_out,
                "also write tracking.csv, tracking-tse.png and tracking-traces.png here");
  t->add_flag("--no-tuned", c->no_tuned, "skip the grid search of the tuned column");
  t->callback([c] { c->tracking_chosen = true; });
}

int RunTrackingCommand(Choices& c) {
  c.tracking.tuned = !c.no_tuned;
  absl::StatusOr<std::vector<ccbeta::paper::TrackingRow>> rows =
      ccbeta::paper::RunTracking(c.tracking);
  if (!rows.ok()) {
    std::cerr << "ccbeta-paper: " << rows.status().message() << "\n";
    return 2;
  }
  std::cout << (c.format == "csv" ? ccbeta::paper::FormatTrackingCsv(*rows)
                                  : ccbeta::paper::FormatTrackingText(*rows, c.tracking));
  if (!c.tracking_out.empty()) {
    if (absl::Status s = ccbeta::paper::WriteTrackingPlots(*rows, c.tracking, c.tracking_out);
        !s.ok()) {
      std::cerr << "ccbeta-paper: " << s.message() << "\n";
      return 1;
    }
    std::cerr << "wrote " << c.tracking_out << "/tracking.csv, tracking-tse.png, "
              << "tracking-traces.png\n";
  }
  return 0;
}

int RunCtrCommand(const Choices& c) {
  if (2 * c.ctr.window > c.ctr.episodes) {
    std::cerr << "ccbeta-paper: --window must be at most half of --episodes\n";
    return 2;
  }
  const auto rows = ccbeta::paper::RunCtrExperiment(c.ctr_figure, c.ctr);
  std::cout << (c.format == "csv" ? ccbeta::paper::FormatCtrCsv(rows)
                                  : ccbeta::paper::FormatCtrText(c.ctr_figure, rows, c.ctr));
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"The simulation experiments of Pendrith & Ryan (1997), \"Estimator variance "
               "in reinforcement learning\": Tables 1 and 2, Figures 3 and 4."};
  app.require_subcommand(1);
  Choices c;
  AddTableCommands(&app, &c);
  AddFigureCommands(&app, &c);
  AddCtrCommands(&app, &c);
  AddTrackingCommand(&app, &c);
  CLI11_PARSE(app, argc, argv);
  if (c.tracking_chosen) return RunTrackingCommand(c);
  if (c.ctr_figure != 0) return RunCtrCommand(c);
  if (c.table != 0) return RunTable(c.table, c.experiment, c.format);
  return RunFigure(c.figure_number, c.figure);
}
