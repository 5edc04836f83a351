// ccbeta-paper: the simulation experiments of Pendrith & Ryan (1997).
//
//   ccbeta-paper table1 [--runs N] [--seed S] [--format=text|csv]
//   ccbeta-paper table2 [--runs N] [--seed S] [--format=text|csv]
//   ccbeta-paper figure3 [--out DIR] [--seed S] [--run R]
//   ccbeta-paper figure4 [--out DIR] [--seed S] [--run R]

#include <iostream>
#include <string>

#include "CLI/CLI.hpp"
#include "sim/paper/experiments.h"
#include "sim/paper/figures.h"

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

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"The simulation experiments of Pendrith & Ryan (1997), \"Estimator variance "
               "in reinforcement learning\": Tables 1 and 2, Figures 3 and 4."};
  app.require_subcommand(1);

  ExperimentOptions experiment;
  std::string format = "text";
  FigureOptions figure;
  int table_number = 0, figure_number = 0;

  for (int n : {1, 2}) {
    CLI::App* table = app.add_subcommand(
        "table" + std::to_string(n),
        n == 1 ? "Experiment 1 (noisy zero): TSE and std dev of the estimate per rule"
               : "Experiment 2 (noisy step): TSE and steps to crossing per rule");
    table->add_option("--runs", experiment.runs, "independent noise sequences")
        ->capture_default_str()
        ->check(CLI::PositiveNumber);
    table->add_option("--seed", experiment.seed, "base seed")->capture_default_str();
    table->add_option("--format", format, "output format")
        ->capture_default_str()
        ->check(CLI::IsMember({"text", "csv"}));
    table->callback([&table_number, n] { table_number = n; });
  }
  for (int n : {3, 4}) {
    CLI::App* fig = app.add_subcommand(
        "figure" + std::to_string(n),
        n == 3 ? "Fixed and reducing beta around the step (steps 390-440): CSV and PNG"
               : "ccBeta around the step (steps 390-440), with its step size: CSV and PNG");
    fig->add_option("--out", figure.out_dir, "folder for figureN.csv, .gp and .png")
        ->capture_default_str();
    fig->add_option("--seed", figure.seed, "base seed")->capture_default_str();
    fig->add_option("--run", figure.run, "which noise sequence of the seed")
        ->capture_default_str();
    fig->callback([&figure_number, n] { figure_number = n; });
  }

  CLI11_PARSE(app, argc, argv);
  if (table_number != 0) return RunTable(table_number, experiment, format);
  return RunFigure(figure_number, figure);
}
